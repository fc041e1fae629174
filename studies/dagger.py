"""In-process study of DAgger for the XCSF policy (issue 19): which labels, continue or
retrain, and the honest baseline of as many plain demonstrations at the same QOPS plans.

    python studies/dagger.py [--seeds 0 1] [--rounds 3] [--targets 40] [--states 120]
                             [--stride 2] [--iterations 40000]
                             [--variants traj plan fb warm none retrain wide]
                             [--near R] [--out DIR]
    python studies/dagger.py --merge DIR... --out results/dagger_study   # one table
    python studies/dagger.py --cost 30 60 120 240 --out DIR             # labelling cost

No ROS: the cores the nodes wrap (qops_node.planner / labels, xcsf_policy_node.xcsf,
arm_sim_node.episodes). Per training seed:
- base: XCSF (the paper's settings, 100k iterations) on the 100 learning demonstrations;
- dagger (labels 'plan' or 'fb'): R rounds; in round r the current policy plays one episode
  toward each of `targets` targets uniform over the joint box (seeded, never the test grid),
  `states` visited states (spread over the episodes, uniform over their steps) are labelled
  by QOPS (plan: first action of a plan from the state, qops_node.labels.plan_labels; traj:
  every `stride`-th step of those plans; fb: the feedback law of the target's plan from the
  start posture at the state's step; warm: traj, each plan started from the rest of the
  target's own plan from the start posture, warm_labels; none: nothing labelled, the
  control), join the
  aggregate (demonstrations + every label so far), and the same population learns
  `iterations` more iterations on the aggregate; with --near R only visited states within R
  of the aggregate's inputs are labelled;
- retrain: a new population (100k + R x iterations) on the final aggregate of the first
  variant;
- wide: XCSF on demonstrations of 100 + P targets (P: the plans the first variant used beyond the
  demonstrations; the first 100 the learning targets, the rest uniform over the joint box),
  the same iterations in all as 'plan'.
Every policy is scored on the 121 test targets (one noise draw, eval seed 7) and per round
on 100 validation targets uniform over the joint box (seeded). Writes OUT/table.md and
OUT/study.json (caches under OUT/cache, not committed).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from arm_sim_node.episodes import run_episodes
from arm_sim_node.plant import DEFAULT, forward_kinematics
from arm_sim_node.task import TargetSet, learning_targets, reduced_indices, test_targets
from qops_node import dataset as demos
from qops_node.labels import (Labels, feedback_labels, plan_labels, subsample,
                              trajectory_labels)
from qops_node.planner import PlannerSettings, Plans, plan, plan_warm
from scipy.spatial import cKDTree
from xcsf_policy_node.params import train_config
from xcsf_policy_node.policy import XCSFPolicy, normalise_states
from xcsf_policy_node import population_file
from xcsf_policy_node.continued import continued, copy_model
from xcsf_policy_node.run_selection import workspace_targets
from xcsf_policy_node.xcsf import XCSF

SETTINGS = PlannerSettings(aim_radius=0.0)   # the experiments' qops.aim_radius
NOISE = 0.02
BASE_ITERS = 100_000
WARM_SCALES = (0.8, 1.0, 1.25)
"""warm_labels' durations: the reference's remaining steps times these."""


def log(*a) -> None:
    print(time.strftime('%H:%M:%S'), *a, flush=True)


def cached_demos(path: Path, targets: TargetSet, seed: int = 0) -> demos.Dataset:
    if path.exists():
        return demos.load(path)
    ds = demos.generate_demonstrations(targets, seed=seed, noise_std=NOISE, settings=SETTINGS)
    demos.save(path, ds)
    return ds


def score(model: XCSF, q: np.ndarray, seed: int) -> np.ndarray:
    """J (n,) of one episode per target q (n, 2)."""
    return run_episodes(XCSFPolicy(model), q, seed=seed, noise_std=NOISE).J


def test_row(model: XCSF, test: TargetSet, red: np.ndarray, qops_J: np.ndarray) -> dict:
    J = score(model, test.q, 7)
    return {'full': float(J.mean()), 'reduced': float(J[red].mean()),
            'full_pct': float(100 * J.mean() / qops_J.mean()),
            'reduced_pct': float(100 * J[red].mean() / qops_J[red].mean())}


def visited(model: XCSF, q: np.ndarray, n: int, seed: int, rng: np.random.Generator,
            near: float = 0.0, X: np.ndarray | None = None):
    """n states of the policy's episodes toward q (E, 2), spread over the episodes
    (qops_node.labels.subsample): rows (n, 8) = (episode, t, state), and the results.
    near > 0: only states whose XCSF input lies within `near` (Euclidean, normalised) of a
    row of X (the aggregate's inputs)."""
    res = run_episodes(XCSFPolicy(model), q, seed=seed, noise_std=NOISE, record=True)
    tree = cKDTree(X) if near > 0 else None
    rec = {}
    for e, k in enumerate(res.steps):
        t = np.arange(k)
        if tree is not None:
            t = t[tree.query(normalise_states(res.states[e, :k]))[0] < near]
        if len(t):
            rec[e] = np.column_stack([np.full(len(t), e), t, res.states[e, t]])
    return subsample(rec, np.arange(len(q)), n, rng), res


def resample(U: np.ndarray, n: int) -> np.ndarray:
    """Controls (m, 6) stretched to (n, 6), linear in normalised time."""
    s = np.linspace(0, len(U) - 1, n)
    i = np.floor(s).astype(np.int64)
    j, f = np.minimum(i + 1, len(U) - 1), (s - i)[:, None]
    return (1 - f) * U[i] + f * U[j]


def warm_plans(S: np.ndarray, E: np.ndarray, ref: Plans, scales: tuple = WARM_SCALES
               ) -> tuple[Plans, np.ndarray, np.ndarray]:
    """Plans from states S (n, 6) of episodes E (n,) that continue the mode of QOPS's own
    plan toward each episode's target (ref, one plan per episode): the state's nearest
    reference point t' (joint angles, velocities x 0.1 s), then plans of rem x scales steps
    (rem = N - t') from the state, each started from the rest of the reference's controls
    stretched to its length (planner.plan_warm); the best J's plan is kept. Returns the
    plans of the rows `warm` that have one, those rows, and the rows left (rem < 10: past
    the reference's end, or no warm plan reached)."""
    w = np.array([1.0, 1.0, 0.1, 0.1])
    tp = np.array([np.argmin((((ref.X[e, :ref.N[e]] - s[2:6]) * w) ** 2).sum(1))
                   for s, e in zip(S, E)], dtype=np.int64)
    rem = ref.N[E] - tp
    warm = np.flatnonzero(rem >= 10)
    if not len(warm):
        return ref.take([]), warm, np.arange(len(S))
    n = np.array([[max(10, int(round(rem[i] * c))) for c in scales] for i in warm]).ravel()
    rows = np.repeat(warm, len(scales))
    U0 = np.zeros((len(n), n.max(), 6))
    for k, (i, m) in enumerate(zip(rows, n)):
        U0[k, :m] = resample(ref.U[E[i], tp[i]:ref.N[E[i]]], m)
    p = plan_warm(forward_kinematics(S[rows, 0:2]), S[rows, 2:6], n, U0, SETTINGS)
    J = np.where(p.reached, p.J, -np.inf).reshape(len(warm), len(scales))
    ok = np.isfinite(J.max(1))
    best = np.arange(len(warm)) * len(scales) + np.argmax(J, 1)
    return p.take(best[ok]), warm[ok], np.setdiff1d(np.arange(len(S)), warm[ok])


def warm_labels(S: np.ndarray, planned: tuple, stride: int
                ) -> tuple[np.ndarray, np.ndarray, int]:
    """Labelled pairs (states, actions) of states S (n, 6): every stride-th step of their
    warm plans (planned = warm_plans(S, ...); labels.trajectory_labels); the rows without one
    get the cold plans of plan_labels. Returns (states, actions, number of cold rows)."""
    p, warm, cold = planned
    XS, A = [np.zeros((0, 6))], [np.zeros((0, 6))]
    parts = [] if not len(warm) else [(Labels(np.zeros((len(warm), 6)), np.ones(len(warm), bool),
                                              plan_set=p), S[warm])]
    if len(cold):
        parts.append((plan_labels(S[cold], SETTINGS), S[cold]))
    for lab, states in parts:
        x, a = trajectory_labels(lab, states, stride)
        XS.append(x)
        A.append(a)
    return np.concatenate(XS), np.concatenate(A), len(cold)


def dagger(base: XCSF, X: np.ndarray, Y: np.ndarray, labels: str, a, seed: int,
           val_q: np.ndarray) -> tuple[XCSF, np.ndarray, np.ndarray, list]:
    """R rounds of corrections (module docstring) from a copy of base; returns the model,
    the aggregate X, Y and the rounds (round 0: base)."""
    rng = np.random.default_rng(1000 + seed)
    model = copy_model(base)
    rounds = [{'round': 0, 'states': 0, 'labelled_total': 0, 'plans': 0,
               'val_J': float(score(model, val_q, 300).mean())}]
    plans, n_lab = 0, 0
    for r in range(1, a.rounds + 1):
        t0 = time.perf_counter()
        q = workspace_targets(a.targets, 100 + r)
        rows, res = visited(model, q, a.states, 200 + r, rng, getattr(a, 'near', 0.0), X)
        S, T, E = rows[:, 2:8], rows[:, 1].astype(int), rows[:, 0].astype(int)
        t_play = time.perf_counter() - t0
        if labels == 'none' or not len(S):   # the control (or no state near the aggregate)
            XS, A = np.zeros((0, 6)), np.zeros((0, 6))
        elif labels == 'warm':
            ref = plan(forward_kinematics(q), settings=SETTINGS)
            XS, A, _ = warm_labels(S, warm_plans(S, E, ref), a.stride)
            plans += len(S) + len(q)
        elif labels in ('plan', 'traj'):
            lab = plan_labels(S, SETTINGS)
            plans += lab.plans
            XS, A = (S[lab.ok], lab.actions[lab.ok]) if labels == 'plan' else \
                trajectory_labels(lab, S, a.stride)
        else:
            p = plan(forward_kinematics(q), settings=SETTINGS)
            XS, A = S, feedback_labels(S, T, p, E)
            plans += len(q)
        t_label = time.perf_counter() - t0 - t_play
        n_lab += len(XS)
        X = np.concatenate([X, normalise_states(XS)])
        Y = np.concatenate([Y, A])
        model = continued(model, X, Y, a.iterations, np.random.default_rng([seed, r]))
        t_learn = time.perf_counter() - t0 - t_play - t_label
        val = float(score(model, val_q, 300).mean())
        rounds.append({'round': r, 'states': len(S), 'labelled_total': n_lab, 'plans': plans,
                       'val_J': val, 'play_J': float(res.J.mean()), 'play_s': round(t_play, 1),
                       'label_s': round(t_label, 1), 'learn_s': round(t_learn, 1),
                       'size': model.pop.size})
        log(f"  {labels} round {r}: {rounds[-1]}")
    return model, X, Y, rounds


def wide_targets(n_extra: int, seed: int) -> TargetSet:
    lt = learning_targets(0)
    q = workspace_targets(n_extra, 5000 + seed)
    qq = np.concatenate([lt.q, q])
    return TargetSet('wide', qq, forward_kinematics(qq, DEFAULT))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--seeds', type=int, nargs='+', default=[0])
    ap.add_argument('--rounds', type=int, default=4)
    ap.add_argument('--targets', type=int, default=60)
    ap.add_argument('--states', type=int, default=120, help='states labelled per round')
    ap.add_argument('--stride', type=int, default=2, help='traj: every stride-th plan step')
    ap.add_argument('--iterations', type=int, default=50_000)
    ap.add_argument('--base-iterations', type=int, default=BASE_ITERS)
    ap.add_argument('--near', type=float, default=0.0,
                    help='label only visited states within this distance of the aggregate')
    ap.add_argument('--variants', nargs='+', default=['traj', 'plan', 'fb', 'retrain', 'wide'])
    ap.add_argument('--out', type=Path, default=Path('results/dagger_study'))
    ap.add_argument('--cost', type=int, nargs='*', default=None, metavar='B',
                    help='only measure the labelling cost for batches of B states (cost.md)')
    ap.add_argument('--merge', type=Path, nargs='*', default=None, metavar='DIR',
                    help='only merge the study.json of these runs into OUT/table.md')
    a = ap.parse_args(argv)
    (a.out / 'cache').mkdir(parents=True, exist_ok=True)
    if a.merge is not None:
        merged: dict = {}
        for d in a.merge:
            st = json.loads((d / 'study.json').read_text())
            for k, v in st.items():
                if k.isdigit():
                    merged.setdefault(k, {}).update(v)
                else:
                    merged.setdefault(k, {d.name: v} if k == 'args' else v)
                    if k == 'args':
                        merged[k][d.name] = v
        (a.out / 'study.json').write_text(json.dumps(merged, indent=1))
        write_table(merged, a.out / 'table.md')
        return 0
    if a.cost is not None:
        return label_cost(a.cost or [25, 50, 100, 200, 400], a.out)
    test, red = test_targets(), reduced_indices(test_targets())
    ds = cached_demos(a.out / 'cache' / 'learning.npz', learning_targets(0))
    qops = cached_demos(a.out / 'cache' / 'test.npz', test)
    log(f"QOPS test: full {qops.J.mean():.2f} reduced {qops.J[red].mean():.2f}")
    X0, Y0 = normalise_states(ds.states), ds.actions
    cfg = train_config({'train_iterations': a.base_iterations, 'train_max_size': 6400,
                        'train_beta': 1.0})
    val_q = workspace_targets(100, 77)
    out_file = a.out / 'study.json'
    study = json.loads(out_file.read_text()) if out_file.exists() else {}
    study['qops'] = {'full': float(qops.J.mean()), 'reduced': float(qops.J[red].mean())}
    study['args'] = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(a).items()}
    for seed in a.seeds:
        rows = study.setdefault(str(seed), {})
        t0 = time.perf_counter()
        bf = a.out / 'cache' / f'base_{seed}_{a.base_iterations}.npz'
        if bf.exists():
            base = population_file.load(bf)
        else:
            base = XCSF(6, 6, cfg).fit(X0, Y0, rng=seed)
            population_file.save(base, bf)
        rows['base'] = {**test_row(base, test, red, qops.J), 'plans': 100,
                        'learn_s': round(time.perf_counter() - t0, 1)}
        log(f"seed {seed} base {rows['base']}")
        plans_used = None
        for v in [v for v in a.variants if v in ('traj', 'plan', 'fb', 'warm', 'none')]:
            model, X, Y, rnd = dagger(base, X0, Y0, v, a, seed, val_q)
            rows[f'dagger_{v}'] = {**test_row(model, test, red, qops.J),
                                   'plans': 100 + rnd[-1]['plans'], 'rounds': rnd}
            log(f"seed {seed} dagger_{v} {rows[f'dagger_{v}']}")
            out_file.write_text(json.dumps(study, indent=1))
            if v == a.variants[0]:
                plans_used = rnd[-1]['plans']
                if 'retrain' in a.variants:
                    m2 = XCSF(6, 6, cfg.replace(iterations=a.base_iterations + a.rounds * a.iterations))
                    m2.fit(X, Y, rng=seed)
                    rows[f'retrain_{v}'] = {**test_row(m2, test, red, qops.J),
                                            'plans': 100 + plans_used}
                    log(f"seed {seed} retrain {rows[f'retrain_{v}']}")
        if 'wide' in a.variants:
            n_extra = plans_used if plans_used is not None else a.rounds * a.states
            wt = wide_targets(n_extra, seed)
            wd = cached_demos(a.out / 'cache' / f'wide_{n_extra}_{seed}.npz', wt)
            m3 = XCSF(6, 6, cfg.replace(iterations=a.base_iterations + a.rounds * a.iterations))
            m3.fit(normalise_states(wd.states), wd.actions, rng=seed)
            rows['wide_demos'] = {**test_row(m3, test, red, qops.J), 'plans': len(wt)}
            log(f"seed {seed} wide {rows['wide_demos']}")
        out_file.write_text(json.dumps(study, indent=1))
        write_table(study, a.out / 'table.md')
    return 0


def label_cost(sizes: list[int], out: Path) -> int:
    """Wall time of plan_labels (with trajectory_labels, stride 2) for B states visited by a
    base policy (seed 0), per size B: OUT/cost.md."""
    ds = demos.load(out / 'cache' / 'learning.npz')
    cfg = train_config({'train_iterations': 20000, 'train_max_size': 6400, 'train_beta': 1.0})
    model = XCSF(6, 6, cfg).fit(normalise_states(ds.states), ds.actions, rng=0)
    rows, _ = visited(model, workspace_targets(100, 9), max(sizes), 9,
                      np.random.default_rng(9))
    plan_labels(rows[:2, 2:8], SETTINGS)    # kernels loaded
    lines = ['| states B | label s | s per state | labelled pairs (stride 2) |', '|---|---|---|---|']
    for B in sizes:
        t0 = time.perf_counter()
        lab = plan_labels(rows[:B, 2:8], SETTINGS)
        S, _ = trajectory_labels(lab, rows[:B, 2:8], 2)
        dt = time.perf_counter() - t0
        lines.append(f"| {B} | {dt:.2f} | {dt / B:.3f} | {len(S)} |")
        log(lines[-1])
    (out / 'cost.md').write_text('\n'.join(lines) + '\n')
    return 0


def write_table(study: dict, path: Path) -> None:
    """Markdown: one line per (row, seed) with %QOPS, plus per-row means over seeds."""
    seeds = [k for k in study if k.isdigit()]
    names = sorted({n for s in seeds for n in study[s]})
    lines = [f"QOPS: full {study['qops']['full']:.2f} J, reduced {study['qops']['reduced']:.2f} J "
             f"(121 test targets, one draw, eval seed 7). Args: {json.dumps(study['args'])}", '',
             '| row | seed | QOPS plans | full J | full %QOPS | reduced J | reduced %QOPS |',
             '|---|---|---|---|---|---|---|']
    for n in names:
        got = [(s, study[s][n]) for s in seeds if n in study[s]]
        for s, r in got:
            lines.append(f"| {n} | {s} | {r['plans']} | {r['full']:.2f} | {r['full_pct']:.0f}% | "
                         f"{r['reduced']:.2f} | {r['reduced_pct']:.0f}% |")
        if len(got) > 1:
            f = [r['full_pct'] for _, r in got]
            d = [r['reduced_pct'] for _, r in got]
            lines.append(f"| **{n}** | mean of {len(got)} (min) | | | **{np.mean(f):.0f}%** "
                         f"({min(f):.0f}%) | | **{np.mean(d):.0f}%** ({min(d):.0f}%) |")
    lines += ['', '| row | seed | round | states | labelled total | plans | val J | play J | '
              'play s | label s | learn s |', '|---|---|---|---|---|---|---|---|---|---|---|']
    for n in names:
        for s in seeds:
            for r in study[s].get(n, {}).get('rounds', []):
                g = lambda k: r.get(k, '')  # noqa: E731 (round 0: the base, nothing played)
                lines.append(f"| {n} | {s} | {r['round']} | {r['states']} | {r['labelled_total']} "
                             f"| {r['plans']} | {r['val_J']:.2f} | {g('play_J') and round(g('play_J'), 2)} | "
                             f"{g('play_s')} | {g('label_s')} | {g('learn_s')} |")
    path.write_text('\n'.join(lines) + '\n')


if __name__ == '__main__':
    sys.exit(main())
