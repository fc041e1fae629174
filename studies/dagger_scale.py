"""The correction stage through the processes at other scales (issue 19): more rounds, a
larger XCSF population, more iterations, over training seeds. Each run is the dagger
pipeline (`ros_ws/config/dagger.yaml` with the variant's --set lines, no search from the
DAgger policy), so its numbers are those `make experiment` gives.

    python studies/dagger_scale.py [--variants paper n25k ...] [--seeds 0 1 2]
                                   [--out results/dagger_study/scale] [--table]

Writes OUT/table.md and OUT/study.json; the runs (results directories with their caches)
go to OUT/runs/<variant>_s<seed>/, not committed; a rerun finds their stages cached.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

CONFIG = 'ros_ws/config/dagger.yaml'
COMMON = ['experiment.dagger_tune=false']
VARIANTS: dict[str, list[str]] = {
    'paper': [],                                              # dagger.yaml: 4 rounds, N 6,400
    'rounds12': ['experiment.dagger_rounds=12', 'experiment.wide_demos=false'],
    'n25k': ['experiment.dagger_rounds=6', 'xcsf_policy.train_max_size=25600',
             'experiment.wide_demos=false'],
    'n25k_it2': ['experiment.dagger_rounds=6', 'xcsf_policy.train_max_size=25600',
                 'xcsf_policy.train_iterations=200000', 'experiment.dagger_iterations=80000',
                 'experiment.wide_demos=false'],
}
"""Variant -> --set lines beyond COMMON and the run's name and seed."""


def run(variant: str, seed: int, out: Path) -> dict:
    """One pipeline run; its report.json."""
    name = f'{variant}_s{seed}'
    sets = COMMON + VARIANTS[variant] + [f'experiment.name={name}',
                                         f'xcsf_policy.train_seed={seed}']
    cmd = [sys.executable, '-m', 'ceps_node.experiment', '--config', CONFIG,
           '--results-dir', str(out / 'runs'), *[a for s in sets for a in ('--set', s)]]
    t0 = time.perf_counter()
    print(time.strftime('%H:%M:%S'), name, ' '.join(sets), flush=True)
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode:
        raise RuntimeError(f"{name} failed: {done.stderr[-3000:]}")
    rep = json.loads((out / 'runs' / name / 'report.json').read_text())
    print(time.strftime('%H:%M:%S'), name, f'done in {time.perf_counter() - t0:.0f} s', flush=True)
    return rep


def summary(rep: dict) -> dict:
    """The rows' noise-averaged J and %QOPS, the rounds' val J and the stage's seconds."""
    q = rep['table1']['qops']
    rows = {}
    for row, st in rep['noise_averaged'].items():
        rows[row] = {s: {'J': st[s]['mean'], 'pct': 100 * st[s]['mean'] / q[s]['mean'],
                         'reached': st[s]['reached']} for s in ('full', 'reduced')}
    rounds = rep['dagger_rounds']
    return {'rows': rows, 'val_J': [r['val_J'] for r in rounds],
            'plans': rounds[-1]['plans'], 'labelled': rounds[-1]['labelled_total'],
            'stage_s': sum(r['seconds'] for r in rounds[1:]),
            'machine': rep['provenance']['machine'], 'commit': rep['provenance']['commit']}


def write_table(study: dict, path: Path) -> None:
    lines = ['Noise-averaged J (10 draws) of the 121 test targets and %QOPS (QOPS: the run\'s '
             'own demonstrations of them), full / reduced set; val J: the rounds\' policies on '
             '100 workspace targets (round 0: the trained population). Sets: ' +
             '; '.join(f"{v}: {' '.join(VARIANTS[v]) or 'dagger.yaml'}" for v in VARIANTS), '',
             '| variant | seed | XCSF | XCSF + DAgger | wide demos | QOPS plans | labelled pairs | '
             'stage s | val J per round |', '|---|---|---|---|---|---|---|---|---|']

    def cell(s: dict, row: str) -> str:
        r = s['rows'].get(row)
        return 'n/a' if not r else (f"{r['full']['J']:.2f} ({r['full']['pct']:.0f}%) / "
                                    f"{r['reduced']['J']:.2f} ({r['reduced']['pct']:.0f}%)")

    for key in sorted(study):
        s = study[key]
        v, seed = key.rsplit('_s', 1)
        lines.append(f"| {v} | {seed} | {cell(s, 'xcsf')} | {cell(s, 'dagger')} | "
                     f"{cell(s, 'wide_demos')} | 100 + {s['plans']} | {s['labelled']} | "
                     f"{s['stage_s']:.0f} | {', '.join(f'{j:.1f}' for j in s['val_J'])} |")
    for v in VARIANTS:                      # the mean over a variant's seeds
        runs = [study[k] for k in sorted(study) if k.rsplit('_s', 1)[0] == v]
        if len(runs) > 1:
            mean = {'rows': {row: {s: {q: float(np.mean([r['rows'][row][s][q] for r in runs]))
                                       for q in ('J', 'pct')} for s in ('full', 'reduced')}
                             for row in runs[0]['rows']}}
            lines.append(f"| **{v}** | mean of {len(runs)} | {cell(mean, 'xcsf')} | "
                         f"{cell(mean, 'dagger')} | {cell(mean, 'wide_demos')} | | | | |")
    m = next(iter(study.values()))['machine'] if study else {}
    lines += ['', f"Machine: {m.get('cpu')} ({m.get('simd')}, {m.get('cores')} cores)."]
    path.write_text('\n'.join(lines) + '\n')


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--variants', nargs='+', default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument('--seeds', type=int, nargs='+', default=[0])
    ap.add_argument('--out', type=Path, default=Path('results/dagger_study/scale'))
    ap.add_argument('--table', action='store_true', help='only rewrite OUT/table.md')
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    f = a.out / 'study.json'
    study = json.loads(f.read_text()) if f.exists() else {}
    if a.table:
        write_table(study, a.out / 'table.md')
        return 0
    for v in a.variants:
        for seed in a.seeds:
            study[f'{v}_s{seed}'] = summary(run(v, seed, a.out))
            f.write_text(json.dumps(study, indent=1) + '\n')
            write_table(study, a.out / 'table.md')
    return 0


if __name__ == '__main__':
    sys.exit(main())
