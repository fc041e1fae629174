"""The experiment's report: report.json (schema of DESIGN.md section 5) and table1.md.

ROS-free. `build_report` assembles the report from per-target results of the 121 test
targets; `validate_report` checks the schema (raises ValueError naming the first problem);
`table1_markdown` renders our Table 1 beside the paper's. `noise_averaged` summarises the
policies over several noise draws of every test episode (one draw, the paper's protocol,
moves a full-set mean by about +-0.5 J: more than a small CEPS gain).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

PAPER_TABLE1 = {
    'qops': {'full': (25.85, 7.5, 100), 'reduced': (27.27, 1.8, 100)},
    'xcsf': {'full': (-3.59, 45.8, 12), 'reduced': (26.95, 1.9, 99)},
    'ceps': {'full': (9.32, 22.0, 32), 'reduced': (24.06, 10.6, 88)},
}
"""Paper's Table 1: (mean, sd, %QOPS) per row and set."""
PAPER_TIMINGS = {'qops_plan_per_trajectory': '~600 s (~10 min)', 'xcsf_per_trajectory': '~2.0 s',
                 'xcsf_train': 'not reported',
                 'ceps_total': '~11 days (484,000 trajectories x ~2 s)'}
ROWS = ('qops', 'xcsf', 'ceps')
OPTIONAL_ROWS = ('dagger', 'wide_demos', 'dagger_tuned', 'wide_tuned')
"""Rows beyond the paper's, in the report only when their stage ran (correction.py)."""
ROW_NAMES = {'qops': 'QOPS', 'xcsf': 'XCSF', 'ceps': '+CEPS', 'dagger': 'XCSF + DAgger',
             'wide_demos': 'XCSF, wide demos', 'dagger_tuned': 'XCSF + DAgger + search',
             'wide_tuned': 'XCSF, wide demos + search'}
PAIRED = {'dagger_tuned': 'dagger', 'wide_tuned': 'wide_demos'}
"""Rows also compared with the policy they started from (noise_averaged's diff_vs_<row>)."""
TIMING_KEYS = ('qops_plan_per_trajectory', 'xcsf_train', 'xcsf_per_trajectory', 'ceps_total')


OPTIMIZER_NAMES = {'ceps': 'CEPS', 'sep_cma': 'sep-CMA-ES'}


def optimizer_name(optimizer: str) -> str:
    """Display name of a ceps node `optimizer` value ('ceps' -> 'CEPS', ...)."""
    return OPTIMIZER_NAMES.get(optimizer, optimizer)


def optimizer_label(report: dict) -> str:
    """Display name of the optimiser the report's ceps node ran ('CEPS', 'sep-CMA-ES')."""
    return optimizer_name(report.get('config', {}).get('nodes', {}).get('ceps', {})
                          .get('optimizer', 'ceps'))


def row_names(report: dict) -> dict:
    """Display names of the rows; the policy-search rows name the optimiser that ran (the
    paper's '+CEPS' where no search started from the XCSF policy)."""
    name = optimizer_label(report)
    ran = bool(report.get('table1', {}).get('ceps', True))
    return {**ROW_NAMES, 'ceps': f'+{name}' if ran else '+CEPS',
            'dagger_tuned': f'XCSF + DAgger + {name}', 'wide_tuned': f'XCSF, wide demos + {name}'}


def set_stats(J: np.ndarray, reached: np.ndarray) -> dict:
    """{'mean', 'sd', 'reached'} of per-target J (n,) and reached flags (n,)."""
    J = np.asarray(J, dtype=float)
    return {'mean': float(np.mean(J)), 'sd': float(np.std(J)),
            'reached': float(np.mean(np.asarray(reached, dtype=bool)))}


def table1_of(per_target: dict, reduced: list[int]) -> dict:
    """Table 1 of one run: row -> {'full', 'reduced'} x {'mean', 'sd', 'reached', 'pct_qops'}
    from per_target: row -> {'J': (n,), 'reached': (n,)} (a missing row gives {})."""
    red = [int(i) for i in reduced]
    table1 = {}
    rows = ROWS + tuple(r for r in OPTIONAL_ROWS if per_target.get(r))
    for row in rows:
        res = per_target.get(row)
        if not res:
            table1[row] = {}
            continue
        J, reached = np.asarray(res['J'], float), np.asarray(res['reached'], bool)
        table1[row] = {'full': set_stats(J, reached), 'reduced': set_stats(J[red], reached[red])}
    if table1['qops']:
        for row in rows:
            for s in ('full', 'reduced'):
                if table1[row]:
                    table1[row][s]['pct_qops'] = 100.0 * table1[row][s]['mean'] / table1['qops'][s]['mean']
    return table1


def build_report(config: dict, targets: dict, per_target: dict, timings: dict,
                 reduced: list[int], extra: dict | None = None) -> dict:
    """Assemble report.json.

    targets: {'test_xy': (121, 2), 'learning_xy': (100, 2)}; per_target: row ->
    {'J': (121,), 'reached': (121,)} (rows missing, e.g. before CEPS ran, are left empty);
    the report lists per-target J under per_target and reached flags under
    per_target_reached, in test-target order;
    timings: seconds under TIMING_KEYS; reduced: indices of the reduced set."""
    red = [int(i) for i in reduced]
    table1, pt, ptr = table1_of(per_target, red), {}, {}
    for row in ROWS + tuple(r for r in OPTIONAL_ROWS if per_target.get(r)):
        res = per_target.get(row)
        pt[row] = [float(j) for j in res['J']] if res else []
        ptr[row] = [bool(r) for r in res['reached']] if res else []
    report = {
        'config': config,
        'table1': table1,
        'targets': {'test_xy': np.asarray(targets['test_xy']).tolist(),
                    'learning_xy': np.asarray(targets['learning_xy']).tolist(), 'reduced': red},
        'per_target': pt,
        'per_target_reached': ptr,
        'timings_s': {k: (float(timings[k]) if timings.get(k) is not None else None)
                      for k in TIMING_KEYS},
    }
    if extra:
        report.update(extra)
    return report


def noise_averaged(repeats: dict, reduced: list[int], baseline: str = 'xcsf') -> dict:
    """Policies over K noise draws of each test episode.

    repeats: row -> {'J': (K, n), 'reached': (K, n)}, draw k of every row on the same
    episode noise. Per row and set: 'mean' (over draws and targets), 'se' (standard error
    over the K draws' means), 'per_draw' (K,) and 'reached'; per other row and set,
    'diff_vs_<baseline>': the paired difference of the draws' means, mean and se (and
    'diff_vs_<start>' for the rows of PAIRED, vs the policy they started from)."""
    red = [int(i) for i in reduced]
    out: dict = {}
    means = {}                                        # (row, set) -> (K,) means of the draws
    for row, res in repeats.items():
        J, reached = np.atleast_2d(np.asarray(res['J'], float)), np.atleast_2d(res['reached'])
        K = J.shape[0]
        out[row] = {}
        for name, cols in (('full', slice(None)), ('reduced', red)):
            m = J[:, cols].mean(axis=1)
            means[row, name] = m
            out[row][name] = {'mean': float(m.mean()), 'se': _se(m), 'per_draw': m.tolist(),
                              'reached': float(np.mean(reached[:, cols]))}
        out[row]['draws'] = K
    for row in out:
        for base in (baseline, PAIRED.get(row)):
            if row == base or base not in out:
                continue
            for name in ('full', 'reduced'):
                d = means[row, name] - means[base, name]
                out[row][name][f'diff_vs_{base}'] = {'mean': float(d.mean()), 'se': _se(d)}
    return out


def over_seeds(runs: list[dict]) -> dict:
    """Table 1 over XCSF training seeds.

    runs: one {'seed', 'table1', 'noise_averaged', 'search_s'} per seed (the first is the
    report's own run; 'search_s': its policy search's wall time, listed as is). Per row and
    set, 'mean', 'sd' (over seeds, ddof 1; None for one seed), 'min',
    'max', 'n' and 'pct_qops' of the seeds' noise-averaged mean J (QOPS: its Table 1 mean,
    the same for every seed); per tuned row, 'diff_vs_xcsf' of the paired seeds. Rows a seed
    did not run (e.g. +CEPS on fewer seeds) are left out of its statistics."""
    def stats(x: list[float]) -> dict:
        a = np.asarray(x, float)
        return {'mean': float(a.mean()), 'sd': float(a.std(ddof=1)) if len(a) > 1 else None,
                'min': float(a.min()), 'max': float(a.max()), 'n': len(a)}

    out: dict = {'seeds': [int(r['seed']) for r in runs],
                 'search_s': [r.get('search_s') for r in runs],
                 'per_seed': [r['table1'] for r in runs],
                 'per_seed_noise_averaged': [r['noise_averaged'] for r in runs]}
    qops = runs[0]['table1'].get('qops') or {}

    def value(r: dict, row: str, name: str) -> float | None:
        if row == 'qops':
            return (r['table1'].get('qops') or {}).get(name, {}).get('mean')
        return (r['noise_averaged'].get(row) or {}).get(name, {}).get('mean')

    for row in ROWS + tuple(r for r in OPTIONAL_ROWS if runs[0]['table1'].get(r)):
        have = [r for r in runs if value(r, row, 'full') is not None]
        if not have:
            out[row] = {}
            continue
        out[row] = {'seeds': [int(r['seed']) for r in have]}
        for name in ('full', 'reduced'):
            st = stats([value(r, row, name) for r in have])
            if qops:
                st['pct_qops'] = 100.0 * st['mean'] / qops[name]['mean']
            if row not in ('qops', 'xcsf'):
                st['diff_vs_xcsf'] = stats([value(r, row, name) - value(r, 'xcsf', name)
                                            for r in have])
            out[row][name] = st
    return out


def _se(x: np.ndarray) -> float | None:
    return float(np.std(x, ddof=1) / np.sqrt(len(x))) if len(x) > 1 else None


def validate_report(report: dict) -> None:
    """Raise ValueError if report does not follow DESIGN.md section 5."""
    def need(cond, what):
        if not cond:
            raise ValueError(f"report.json: {what}")
    for k in ('config', 'table1', 'targets', 'per_target', 'timings_s'):
        need(k in report, f"missing key '{k}'")
    need(isinstance(report['config'], dict), "config must be an object")
    n = len(report['targets'].get('test_xy', []))
    need(n > 0, "targets.test_xy is empty")
    for k in ('test_xy', 'learning_xy', 'reduced'):
        need(k in report['targets'], f"missing targets.{k}")
    need(all(len(p) == 2 for p in report['targets']['test_xy']), "test_xy must be [x, y] pairs")
    need(all(0 <= i < n for i in report['targets']['reduced']), "reduced indices out of range")
    for row in ROWS:
        need(row in report['table1'], f"missing table1.{row}")
        need(row in report['per_target'], f"missing per_target.{row}")
        if not report['table1'][row]:
            continue
        for s in ('full', 'reduced'):
            st = report['table1'][row].get(s)
            need(isinstance(st, dict), f"missing table1.{row}.{s}")
            for k in ('mean', 'sd', 'reached'):
                need(isinstance(st.get(k), (int, float)) and math.isfinite(st[k]),
                     f"table1.{row}.{s}.{k} must be a finite number")
            need(0.0 <= st['reached'] <= 1.0, f"table1.{row}.{s}.reached must be a fraction")
        need(len(report['per_target'][row]) == n, f"per_target.{row} must list {n} test targets")
        need(all(isinstance(j, (int, float)) for j in report['per_target'][row]),
             f"per_target.{row} must list J values")
    need(report['table1']['qops'] != {}, "table1.qops is empty")
    for k in TIMING_KEYS:
        need(k in report['timings_s'], f"missing timings_s.{k}")


def _fmt(st: dict | None) -> tuple[str, str, str]:
    if not st:
        return 'n/a', 'n/a', 'n/a'
    pct = f"{st['pct_qops']:.0f}%" if 'pct_qops' in st else 'n/a'
    return f"{st['mean']:.2f} ± {st['sd']:.1f}", pct, f"{100 * st['reached']:.0f}%"


def table1_markdown(report: dict) -> str:
    """Our Table 1 (full and reduced sets, %QOPS, fraction reached) beside the paper's."""
    t, names = report['table1'], row_names(report)
    lines = ['| | full set | %QOPS | reached | reduced set | %QOPS | reached | paper full | '
             'paper %QOPS | paper reduced | paper %QOPS |',
             '|---|---|---|---|---|---|---|---|---|---|---|']
    for row in ROWS + tuple(r for r in OPTIONAL_ROWS if t.get(r)):
        f, r = _fmt(t[row].get('full') if t[row] else None), _fmt(t[row].get('reduced') if t[row] else None)
        if row in PAPER_TABLE1:
            pf, pr = PAPER_TABLE1[row]['full'], PAPER_TABLE1[row]['reduced']
            paper = f"{pf[0]:.2f} ± {pf[1]} | {pf[2]}% | {pr[0]:.2f} ± {pr[1]} | {pr[2]}%"
        else:
            paper = "not in the paper | | |"
        lines.append(f"| {names[row]} | {f[0]} | {f[1]} | {f[2]} | {r[0]} | {r[1]} | {r[2]} | "
                     f"{paper} |")
    n_full = len(report['targets']['test_xy'])
    n_red = len(report['targets']['reduced'])
    lines += ['', f"Full set: {n_full} test targets; reduced set: {n_red} targets within 0.2 m of "
              "(-0.059, 0.44). J: discounted performance (higher is better), mean ± sd over targets.",
              '']
    na = report.get('noise_averaged')
    if na:
        lines += _noise_averaged_markdown(na, names) + ['']
    if report.get('over_seeds'):
        lines += _over_seeds_markdown(report['over_seeds'], names) + ['']
    lines += ['| timing | ours | paper |', '|---|---|---|']
    estimated = {'ceps_total'} if report.get('timings_extra_s', {}).get('ceps_total_estimated') \
        else set()
    for k in TIMING_KEYS:
        v = report['timings_s'].get(k)
        ours = 'n/a' if v is None else f'{v:.3g} s' + (
            ' (T x the mean of the timed iterations: a resumed run)' if k in estimated else '')
        lines.append(f"| {k} | {ours} | {PAPER_TIMINGS[k]} |")
    return '\n'.join(lines) + '\n'


def _pm(st: dict | None, signed: bool = False) -> str:
    """'mean ± se' of a {'mean', 'se'} entry ('n/a' if missing)."""
    if not st:
        return 'n/a'
    return (f"{st['mean']:+.2f}" if signed else f"{st['mean']:.2f}") + \
        (f" ± {st['se']:.2f}" if st.get('se') is not None else '')


def _noise_averaged_markdown(na: dict, names: dict = ROW_NAMES) -> list[str]:
    K = max(st['draws'] for st in na.values())
    lines = [f'Over {K} noise draws of every test episode (draw 1 is the table above): mean J '
             '± standard error over the draws; "vs XCSF" is the paired difference (same noise).',
             '', '| | full set | reached | vs XCSF | reduced set | reached | vs XCSF |',
             '|---|---|---|---|---|---|---|']
    for row, st in na.items():
        f, r = st['full'], st['reduced']
        lines.append(f"| {names.get(row, row)} | {_pm(f)} | {100 * f['reached']:.0f}% | "
                     f"{_pm(f.get('diff_vs_xcsf'), True)} | {_pm(r)} | {100 * r['reached']:.0f}% | "
                     f"{_pm(r.get('diff_vs_xcsf'), True)} |")
    for row, start in PAIRED.items():
        if row in na and f'diff_vs_{start}' in na[row]['full']:
            d = {s: _pm(na[row][s][f'diff_vs_{start}'], True) for s in ('full', 'reduced')}
            lines += ['', f"{names.get(row, row)} vs {names.get(start, start)}, the policy it "
                      f"started from (paired): full set {d['full']}, reduced set {d['reduced']}."]
    return lines


def _over_seeds_markdown(os_: dict, names: dict = ROW_NAMES) -> list[str]:
    def cell(st: dict | None) -> str:
        if not st:
            return 'n/a'
        sd = f" ± {st['sd']:.2f}" if st.get('sd') is not None else ''
        pct = f" ({st['pct_qops']:.0f}%)" if 'pct_qops' in st else ''
        return f"{st['mean']:.2f}{sd}{pct} [{st['min']:.2f}, {st['max']:.2f}]"

    lines = [f"Over XCSF training seeds {os_['seeds']} (the first is the run above): mean ± sd "
             "over the seeds of the noise-averaged mean J (%QOPS) [min, max]; \"vs XCSF\": the "
             "paired difference.", '',
             '| | seeds | full set | vs XCSF | reduced set | vs XCSF |', '|---|---|---|---|---|---|']
    for row in ROWS + OPTIONAL_ROWS:
        st = os_.get(row)
        if not st:
            continue
        f, r = st['full'], st['reduced']
        lines.append(f"| {names.get(row, row)} | {len(st['seeds'])} | {cell(f)} | "
                     f"{cell(f.get('diff_vs_xcsf'))} | {cell(r)} | {cell(r.get('diff_vs_xcsf'))} |")
    timed = [(s, t) for s, t in zip(os_['seeds'], os_.get('search_s', [])) if t is not None]
    if timed:
        lines += ['', 'Policy search wall time per seed: ' +
                  ', '.join(f'seed {s} {t:,.0f} s' for s, t in timed) + '.']
    return lines


def write_report(report: dict, out_dir: Path | str) -> Path:
    """Validate and write report.json and table1.md into out_dir; returns report.json's path."""
    validate_report(report)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / 'report.json.tmp'
    tmp.write_text(json.dumps(report, indent=1) + '\n')
    tmp.replace(out / 'report.json')
    (out / 'table1.md').write_text(table1_markdown(report))
    return out / 'report.json'
