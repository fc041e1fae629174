"""In-process study for issue 20: which of a distill search's policies to return.

The search returns the mu with the best J on its own iteration's noise draw (one draw per
test target). On seed 2 that policy lost ~3 J on the reduced set, from targets that flip
under other draws. This study replays a finished search in process (from its checkpoint's
settings; the final best is compared with the checkpoint's), keeps every iteration's mu,
and plays each on S fresh selection draws (seeds 1000..) and on the experiment's own
evaluation draws (eval seed 7, 10 draws: report.json's noise_averaged). It then reports
what each selection rule, decided from the search's or the selection draws alone, would
have returned:

- train: the best J on the iteration's draw (the search's `final: best`);
- select: the best mean J over the selection draws;
- select-protect: the same among the mus whose mean J over the targets theta0 reaches (in
  most selection draws) is no lower than theta0's there;
- top5-select: the best mean J over the selection draws among the 5 policies with the best
  J on their iteration's draw (what a search could afford: 5 policies replayed once).

    python studies/distill_selection.py --checkpoint <cache>/ceps-*/checkpoint.npz
        --population <cache>/xcsf-*.npz [--select-draws 5] [--out DIR]

No ROS: the cores the nodes wrap. Writes OUT/table.md and OUT/study.json.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import tempfile
import time
from dataclasses import fields
from pathlib import Path

import numpy as np

from arm_sim_node.task import reduced_indices, test_targets
from ceps_node.optimizers import CEPSConfig
from ceps_node.policies import XCSFVariantPolicy, load_population
from ceps_node.provenance import machine
from ceps_node.search import InProcessEvaluator, run_search, trial_targets
from ceps_node.selection import play_draws

from study_output import write_table

EVAL_SEED, EVAL_DRAWS = 7, 10
"""The experiment's evaluation (experiment_config: eval_seed, eval_repeats)."""
SELECT_SEED0 = 1000
TOP_K = 5


def draws(ev: InProcessEvaluator, theta: np.ndarray, q: np.ndarray, seed: int, K: int
          ) -> tuple[np.ndarray, np.ndarray]:
    """J and reached (K, n) of theta (D,) toward q (n, 2) on K draws of seed, as the
    experiment's evaluation plays them (selection.play_draws)."""
    r = play_draws(ev, theta, q, seed, K)
    return r[:, 1].reshape(K, len(q)), r[:, 2].reshape(K, len(q)) > 0.5


def replay(cfg: CEPSConfig, theta0, ev, model, log, limit: int | None = None
           ) -> tuple[list[dict], np.ndarray]:
    """The search again, iteration by iteration (resumed from a checkpoint of its own):
    [{iteration, J_train, mu (D,)}], best_theta of the end. mu is the iteration's new mu
    (the winning scale of its first generation), J_train its J on the iteration's draw,
    the score `final: best` ranks it by (iteration 0: theta0's)."""
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        ck = Path(tmp) / 'checkpoint.npz'
        while True:
            t0 = time.perf_counter()
            opt = run_search(cfg, theta0, ev, checkpoint=ck, max_iterations=1, model=model)
            if len(opt.history_J) == len(out):
                return out, opt.best_theta
            line = opt.last.get('line_J')     # the scales of (1): mu became the winner
            out.append({'iteration': len(out), 'mu': opt.mu.copy(),
                        'J_train': float(max(line) if line else opt.history_J[-1, 0])})
            log(f"[study] iteration {len(out) - 1}: J {out[-1]['J_train']:.2f} "
                f"({time.perf_counter() - t0:.0f} s)")
            if opt.stop() or len(out) == limit:
                return out, opt.best_theta


def choose(rows: list[dict], protected_J0: float, k: int = TOP_K) -> dict:
    """Index of the candidate each rule returns (rows[0] is theta0)."""
    train = max(range(1, len(rows)), key=lambda i: rows[i]['J_train'])
    select = max(range(len(rows)), key=lambda i: rows[i]['sel_full'])
    ok = [i for i in range(len(rows)) if rows[i]['sel_protected'] >= protected_J0]
    distinct: dict[str, int] = {}       # the best-scored row of each distinct policy
    for i in sorted(range(1, len(rows)), key=lambda i: -rows[i]['J_train']):
        distinct.setdefault(rows[i]['policy'], i)
    top = list(distinct.values())[:k]
    return {'train': train, 'select': select,
            'select-protect': max(ok, key=lambda i: rows[i]['sel_full']),
            f'top{k}-select': max(top, key=lambda i: rows[i]['sel_full'])}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--checkpoint', required=True, help="a finished distill search's checkpoint")
    ap.add_argument('--population', required=True, help='the XCSF population it started from')
    ap.add_argument('--select-draws', type=int, default=5)
    ap.add_argument('--max-iterations', type=int, default=None,
                    help='replay only this many iterations (a quick check)')
    ap.add_argument('--out', default='results/paper_distill/selection_study')
    a = ap.parse_args(argv)
    if not 1 <= a.select_draws <= 50:
        ap.error("--select-draws must be in [1, 50]")
    z = np.load(a.checkpoint, allow_pickle=False)
    c = json.loads(str(z['config']))
    cfg = CEPSConfig(**{f.name: c[f.name] for f in fields(CEPSConfig) if f.name in c})
    if cfg.optimizer != 'gradient' or cfg.step_rule != 'distill':
        ap.error(f"the checkpoint is a {cfg.optimizer}/{cfg.step_rule} search, not gradient/distill")
    model, theta0 = load_population(a.population)
    if not np.array_equal(theta0, z['theta0']):
        ap.error("the population is not the one the checkpoint's search started from")
    test = test_targets()
    q, red = test.q, reduced_indices(test)
    ev = InProcessEvaluator(XCSFVariantPolicy(model), trial_targets(cfg.M, q),
                            horizon=cfg.H, noise_std=cfg.noise_std)
    log = lambda m: print(m, flush=True)
    t_all = time.perf_counter()
    iterates, best = replay(cfg, theta0, ev, model, log, a.max_iterations)
    same = float(np.max(np.abs(best - z['best_theta'])))
    log(f"[study] replayed {len(iterates)} iterations; best differs from the checkpoint's by {same:g}")
    cands = [{'iteration': -1, 'J_train': float('nan'), 'mu': theta0}] + iterates
    S = a.select_draws
    played: dict[str, tuple] = {}   # policy -> its draws: a mu kept by an iteration is played once

    def play(theta: np.ndarray) -> tuple[str, tuple]:
        key = hashlib.sha1(theta.tobytes()).hexdigest()[:12]
        if key not in played:
            played[key] = (draws(ev, theta, q, SELECT_SEED0, S)
                           + draws(ev, theta, q, EVAL_SEED, EVAL_DRAWS))
        return key, played[key]

    _, (_, Rs0, Je0, _) = play(theta0)
    prot = np.flatnonzero(Rs0.mean(axis=0) > 0.5)      # theta0 reaches them in most draws
    rows = []
    for cnd in cands:
        key, (Js, _, Je, Re) = play(cnd['mu'])
        d_full = (Je - Je0).mean(axis=1)                  # paired, per eval draw
        d_red = (Je[:, red] - Je0[:, red]).mean(axis=1)
        rows.append({'iteration': cnd['iteration'], 'J_train': cnd['J_train'],
                     'policy': key,
                     'sel_full': float(Js.mean()), 'sel_protected': float(Js[:, prot].mean()),
                     'eval_full': float(Je.mean()), 'eval_reduced': float(Je[:, red].mean()),
                     'd_full': float(d_full.mean()),
                     'd_full_se': float(d_full.std(ddof=1) / np.sqrt(EVAL_DRAWS)),
                     'd_reduced': float(d_red.mean()),
                     'd_reduced_se': float(d_red.std(ddof=1) / np.sqrt(EVAL_DRAWS)),
                     'reached_full': float(Re.mean()), 'reached_reduced': float(Re[:, red].mean())})
        r = rows[-1]
        log(f"[study] mu {r['iteration']}: select {r['sel_full']:.2f} / protected "
            f"{r['sel_protected']:.2f}; eval {r['d_full']:+.2f} / {r['d_reduced']:+.2f}")
    picks = choose(rows, rows[0]['sel_protected'])
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    mc = machine()
    (out / 'study.json').write_text(json.dumps({
        'machine': mc, 'checkpoint': str(Path(a.checkpoint).parent.name),
        'population': Path(a.population).name, 'config': c, 'select_draws': S,
        'select_seed0': SELECT_SEED0, 'eval_seed': EVAL_SEED, 'eval_draws': EVAL_DRAWS,
        'protected_targets': prot.tolist(), 'best_vs_checkpoint_max_abs': same,
        'rows': rows, 'picks': picks, 'seconds': time.perf_counter() - t_all}, indent=1))
    pick_of = {i: ', '.join(k for k, v in picks.items() if v == i) for i in set(picks.values())}
    lines = [f"# Which mu of a distill search to return ({Path(a.population).name}, "
             f"{model.pop.size} classifiers)", '',
             f"The search replayed in process ({len(iterates)} iterations; its best differs from "
             f"the checkpoint's by {same:g}). Every iteration's mu on {S} selection draws "
             f"(seeds {SELECT_SEED0}..) and on the experiment's {EVAL_DRAWS} evaluation draws "
             f"(eval seed {EVAL_SEED}), paired against theta0 (± se over the draws). "
             f"Protected: the {len(prot)} targets theta0 reaches in most selection draws.", '',
             '| mu of iteration | J, its draw | select: full | select: protected | '
             'eval full (paired) | eval reduced (paired) | reached full / reduced | rule |',
             '|---|---|---|---|---|---|---|---|']
    for i, r in enumerate(rows):
        lines.append(
            f"| {'theta0' if i == 0 else r['iteration']} | "
            f"{'' if i == 0 else format(r['J_train'], '.2f')} | {r['sel_full']:.2f} | "
            f"{r['sel_protected']:.2f} | {r['eval_full']:.2f} ({r['d_full']:+.2f} ± "
            f"{r['d_full_se']:.2f}) | {r['eval_reduced']:.2f} ({r['d_reduced']:+.2f} ± "
            f"{r['d_reduced_se']:.2f}) | {r['reached_full']:.0%} / {r['reached_reduced']:.0%} | "
            f"{pick_of.get(i, '')} |")
    path = write_table(out, lines, f"python studies/distill_selection.py --checkpoint .../"
                       f"{Path(a.checkpoint).parent.name}/checkpoint.npz --population .../"
                       f"{Path(a.population).name} --select-draws {S}",
                       time.perf_counter() - t_all, mc)
    log(f"[study] wrote {path}")


if __name__ == '__main__':
    main()
