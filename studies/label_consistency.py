"""Are QOPS's labels the demonstrator's actions? (issue 19: why DAgger's labels hurt)

    python studies/label_consistency.py [--seeds 0 1 2] [--repeats 3]
                                        [--out results/dagger_study/consistency]

No ROS: the cores the nodes wrap, through studies/dagger.py's helpers (the experiments'
planner settings, noise 0.02, the paper's XCSF preset). Three parts:
- agree: 120 states of the 100 learning demonstrations (seeded), labelled three ways:
  `cold` (qops_node.labels.plan_labels, the pipeline's labels: a plan from the state, its
  duration searched over the re-plan durations), `cold, demo durations` (the same over the
  demonstrations' own durations) and `warm` (dagger.warm_labels: started from the rest of
  the demonstration's own plan). Per phase of the movement: the mean |label - demonstrated
  action| against the mean |action|, and the labels' plan J against the J left to the
  demonstration from that state.
- learn, per training seed: the base population (100k iterations on the demonstrations)
  learns 40k iterations more (3 times, learning rngs [seed, 1..3]: the mean) on (a) the demonstrations alone, (b) + the cold trajectory
  labels (stride 2) of those 120 demonstration states, (c) + their warm labels. The labels
  of (b) and (c) hold no new states but the plans' own: only the labeller differs.
- dagger, per training seed: 4 rounds of 40 episodes and 120 labels (dagger.dagger) with
  labels none (the control), cold (`traj`), warm, and both restricted to visited states
  within 0.1 of the aggregate's inputs (`near`).
Scores: val J on 100 workspace targets (seed 300), test J on the 121 test targets averaged
over 3 draws (7, 8, 9). Writes OUT/study.json and OUT/table.md (caches under OUT/cache).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from arm_sim_node.task import TASK, learning_targets, reduced_indices, test_targets
from ceps_node.provenance import machine
from dagger import (BASE_ITERS, SETTINGS, cached_demos, dagger, log, score, warm_labels,
                    warm_plans)
from qops_node.labels import Labels, plan_labels, trajectory_labels
from qops_node.planner import plan
from study_output import write_table
from xcsf_policy_node import population_file
from xcsf_policy_node.continued import continued
from xcsf_policy_node.params import train_config
from xcsf_policy_node.policy import normalise_states
from xcsf_policy_node.run_selection import workspace_targets
from xcsf_policy_node.xcsf import XCSF

EVAL_SEEDS = (7, 8, 9)
PHASES = ((0.0, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 1.0))
DAGGER = {'none': ('none', 0.0), 'cold': ('traj', 0.0), 'warm': ('warm', 0.0),
          'cold, near': ('traj', 0.1), 'warm, near': ('warm', 0.1)}
"""DAgger rows: name -> (dagger.dagger labels, near radius)."""
ROUNDS = SimpleNamespace(rounds=4, targets=40, states=120, stride=2, iterations=40_000)


def demo_states(ds, n: int = 120, seed: int = 5) -> np.ndarray:
    """n rows of the demonstrations (seeded)."""
    return np.random.default_rng(seed).choice(ds.n_steps, n, replace=False)


def remaining_J(ds, rows: np.ndarray) -> np.ndarray:
    """J (n,) left to each demonstration from its state at rows (discounted from there)."""
    out = np.empty(len(rows))
    for k, r in enumerate(rows):
        idx = np.flatnonzero(ds.episode == ds.episode[r])[ds.t[r]:]
        out[k] = ds.rewards[idx] @ TASK.gamma ** np.arange(len(idx))
    return out


def agree(ds, rows: np.ndarray, cold: Labels, planned: tuple) -> dict:
    """Per labeller and phase: |du|, |u|, label J - remaining J (see the module docstring);
    cold: plan_labels of the states at rows, planned: their warm_plans."""
    S, A, E = ds.states[rows], ds.actions[rows], ds.episode[rows]
    phase = ds.t[rows] / ds.steps[E]
    Jleft = remaining_J(ds, rows)
    out = {}
    for name, lab in (('cold', cold), ('cold, demo durations',
                                       plan_labels(S, SETTINGS, durations=SETTINGS.durations))):
        J = np.full(len(S), np.nan)
        J[lab.ok] = lab.plan_set.J
        out[name] = (lab.actions, J)
    p, warm, _ = planned
    U, J = np.full((len(S), 6), np.nan), np.full(len(S), np.nan)
    U[warm], J[warm] = np.clip(p.U[:, 0], 0.0, 1.0), p.J
    out['warm'] = (U, J)
    table = {}
    for name, (U, J) in out.items():
        table[name] = [{'phase': f'{a:.2f}-{b:.2f}', 'states': int(m.sum()),
                        'du': float(np.nanmean(np.abs(U[m] - A[m]))),
                        'u': float(np.mean(np.abs(A[m]))),
                        'dJ': float(np.nanmean(J[m] - Jleft[m]))}
                       for a, b in PHASES for m in [(phase >= a) & (phase < b)]]
    return table


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2])
    ap.add_argument('--out', type=Path, default=Path('results/dagger_study/consistency'))
    ap.add_argument('--repeats', type=int, default=3,
                    help='learn: continuations per seed and row (learning rngs [seed, 1..])')
    a = ap.parse_args(argv)
    t_start = time.perf_counter()
    cache = a.out / 'cache'
    cache.mkdir(parents=True, exist_ok=True)
    test, red = test_targets(), reduced_indices(test_targets())
    ds = cached_demos(cache / 'learning.npz', learning_targets(0))
    ref = plan(ds.target_xy, settings=SETTINGS)    # the demonstrations' own plans
    rows = demo_states(ds)
    S, E = ds.states[rows], ds.episode[rows]
    cold_lab, planned = plan_labels(S, SETTINGS), warm_plans(S, E, ref)
    study = {'agree': agree(ds, rows, cold_lab, planned), 'seeds': {},
             'command': 'python studies/label_consistency.py --seeds '
                        + ' '.join(map(str, a.seeds)) + f' --repeats {a.repeats}'}
    log('agree', json.dumps(study['agree']))
    X0, Y0 = normalise_states(ds.states), ds.actions
    cold = trajectory_labels(cold_lab, S, 2)
    warm = warm_labels(S, planned, 2)[:2]
    val_q = workspace_targets(100, 77)
    cfg = train_config({'train_iterations': BASE_ITERS, 'train_max_size': 6400,
                        'train_beta': 1.0})

    def scores(model) -> dict:
        J = np.stack([score(model, test.q, s) for s in EVAL_SEEDS])
        return {'val_J': float(score(model, val_q, 300).mean()), 'full': float(J.mean()),
                'reduced': float(J[:, red].mean())}

    for seed in a.seeds:
        bf = cache / f'base_{seed}.npz'
        if not bf.exists():
            population_file.save(XCSF(6, 6, cfg).fit(X0, Y0, rng=seed), bf)
        base = population_file.load(bf)
        rows_s = study['seeds'][str(seed)] = {'base': scores(base)}
        for name, (XS, A) in (('demonstrations', (np.zeros((0, 6)), np.zeros((0, 6)))),
                              ('+ cold labels', cold), ('+ warm labels', warm)):
            got = [scores(continued(base, np.concatenate([X0, normalise_states(XS)]),
                                    np.concatenate([Y0, A]), ROUNDS.iterations,
                                    np.random.default_rng([seed, k])))
                   for k in range(1, a.repeats + 1)]
            rows_s[f'learn: {name}'] = {**{k: float(np.mean([g[k] for g in got])) for k in got[0]},
                                        'repeats': got, 'pairs': len(XS)}
            log(f"seed {seed} learn {name}: {rows_s[f'learn: {name}']}")
        for name, (labels, near) in DAGGER.items():
            args = SimpleNamespace(**vars(ROUNDS), near=near)
            m, _, _, rnd = dagger(base, X0, Y0, labels, args, seed, val_q)
            rows_s[f'dagger: {name}'] = {**scores(m), 'val_by_round': [r['val_J'] for r in rnd],
                                         'pairs': rnd[-1]['labelled_total']}
            log(f"seed {seed} dagger {name}: {rows_s[f'dagger: {name}']}")
        (a.out / 'study.json').write_text(json.dumps(study, indent=1))
    write_table(a.out, table_lines(study), study['command'], time.perf_counter() - t_start, machine())
    return 0


def table_lines(study: dict) -> list[str]:
    """Markdown: the agreement per labeller and phase, then J per row (mean and per seed)."""
    lines = ['Labels of 120 states of the learning demonstrations against the demonstrated '
             'action: mean |du| (|u|: the mean demonstrated activation), and the label plan\'s '
             'J minus the J the demonstration had left from the state.', '',
             '| labeller | ' + ' | '.join(r['phase'] for r in study['agree']['cold']) + ' |',
             '|---|' + '---|' * len(PHASES)]
    for name, ph in study['agree'].items():
        lines.append(f'| {name} | ' + ' | '.join(
            f"{r['du']:.3f} of {r['u']:.3f} ({r['dJ']:+.2f} J)" for r in ph) + ' |')
    seeds = list(study['seeds'])
    names = list(study['seeds'][seeds[0]])
    lines += ['', f"J after learning (val: 100 workspace targets; test: 3 draws), mean over "
              f"seeds {', '.join(seeds)} and (per seed):", '',
              '| row | labelled pairs | val J | test full | test reduced |', '|---|---|---|---|---|']
    for n in names:
        got = [study['seeds'][s][n] for s in seeds]
        cell = lambda k: f"{np.mean([g[k] for g in got]):.2f} (" + ' / '.join(  # noqa: E731
            f"{g[k]:.2f}" for g in got) + ')'
        pairs = ' / '.join(str(g.get('pairs', 0)) for g in got)
        lines.append(f"| {n} | {pairs} | {cell('val_J')} | {cell('full')} | {cell('reduced')} |")
    return lines


if __name__ == '__main__':
    sys.exit(main())
