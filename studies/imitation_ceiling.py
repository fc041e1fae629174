"""How far plain imitation of QOPS takes the XCSF policy (issue 19): more demonstrated
targets, a larger population, and the oracle that is shown the test targets themselves.

    python studies/imitation_ceiling.py [--seeds 0 1 2] [--rows learning wide480 ...]
                                        [--out results/dagger_study/ceiling] [--table]

No ROS: the cores the nodes wrap (qops_node.dataset, xcsf_policy_node.xcsf,
arm_sim_node.episodes), the experiments' settings (aim radius 0, noise 0.02, the paper's
XCSF preset). Each row trains XCSF (training seed s) on QOPS demonstrations of a target set
(ROWS: targets, population size N, iterations) and plays the 121 test targets on 3 noise
draws (seeds 7, 8, 9); J is their mean, %QOPS against QOPS's demonstrations of the test
targets (one draw). The wide target sets are the 100 learning targets plus P targets uniform
over the joint box (seeded, the same for every training seed; never the test grid), like
the pipeline's wide_demos row (other draws). `oracle` is trained on demonstrations of the 121 test targets
(noise seed 1, not the evaluation's): what XCSF makes of the very episodes it is scored on.
The `_rel` rows see the target relative to the arm (RELATIVE); the `_regions` rows train one
population per cell of the joint box (REGIONS).
Writes OUT/table.md and OUT/study.json; demonstrations are cached in OUT/cache (not
committed).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from arm_sim_node.episodes import run_episodes
from arm_sim_node.plant import DEFAULT
from arm_sim_node.task import TargetSet, learning_targets, reduced_indices, test_targets
from dagger import NOISE, cached_demos, log, wide_targets   # studies/dagger.py
from qops_node import dataset as demos
from xcsf_policy_node.params import train_config
from xcsf_policy_node.policy import XCSFPolicy, normalise_states
from xcsf_policy_node.xcsf import XCSF

EVAL_SEEDS = (7, 8, 9)
ROWS: dict[str, tuple[str, int, int]] = {     # name -> (target set, N, iterations)
    'learning': ('learning', 6400, 100_000),        # the paper's XCSF
    'wide480': ('wide480', 6400, 260_000),          # results/dagger's wide_demos budget
    'wide1900': ('wide1900', 6400, 260_000),
    'wide1900_n25k': ('wide1900', 25600, 520_000),
    'oracle': ('test', 6400, 100_000),
    'oracle_n25k': ('test', 25600, 400_000),
    'learning_rel': ('learning', 6400, 100_000),    # target-relative inputs (RELATIVE)
    'wide480_rel': ('wide480', 6400, 260_000),
    'wide1900_regions4': ('wide1900', 6400, 130_000),   # per cell: 4 x wide1900_n25k's / 4
    'wide1900_regions9': ('wide1900', 6400, 130_000),   # per cell: the population grows
}
RELATIVE = {'learning_rel', 'wide480_rel'}
"""Rows whose XCSF sees the target relative to the arm: inputs (q* - q) / 2 (normalised),
q, qdot instead of q*, q, qdot; matched without the per-target slicing (q* is no longer a
leading input constant over an episode)."""


REGIONS = {'wide1900_regions4': (2, 0.25), 'wide1900_regions9': (3, 0.25)}
"""Rows with one population per region: name -> (k, margin). The joint box is cut into
k x k cells; a cell's population (N and iterations of ROWS) learns the demonstrations whose
target lies in the cell widened by `margin` of its width on every side, and answers the
states whose target lies in the cell."""


def cell_of(q: np.ndarray, k: int) -> np.ndarray:
    """Cell index (B,) in [0, k^2) of joint targets q (B, 2) [rad]."""
    lo, hi = np.asarray(DEFAULT.q_min), np.asarray(DEFAULT.q_max)
    c = np.clip(((np.asarray(q) - lo) / (hi - lo) * k).astype(np.int64), 0, k - 1)
    return c[:, 0] * k + c[:, 1]


def in_cell(q: np.ndarray, cell: int, k: int, margin: float) -> np.ndarray:
    """Mask (B,) of joint targets q (B, 2) inside the cell widened by margin x its width."""
    lo, hi = np.asarray(DEFAULT.q_min), np.asarray(DEFAULT.q_max)
    w = (hi - lo) / k
    a = lo + w * np.array([cell // k, cell % k]) - margin * w
    return np.all((q >= a) & (q <= a + (1 + 2 * margin) * w), axis=1)


class RegionPolicy:
    """policy(states (A, 6), episode_indices) -> activations (A, 6): each state answered
    by the population of its target's cell (models[c], c = cell_of(q*, k))."""

    def __init__(self, models: list[XCSF], k: int):
        self.policies, self.k = [XCSFPolicy(m) for m in models], k

    def __call__(self, states: np.ndarray, episode_indices: np.ndarray) -> np.ndarray:
        c, U = cell_of(states[:, :2], self.k), np.empty((len(states), 6))
        for r in np.unique(c):
            U[c == r] = self.policies[r].actions(states[c == r])
        return U


def target_set(name: str) -> TargetSet:
    """'learning', 'test' or 'wide<P>' (the learning targets + P uniform over the box)."""
    if name == 'learning':
        return learning_targets(0)
    if name == 'test':
        return test_targets()
    return wide_targets(int(name[4:]), 0)


def demonstrations(name: str, cache: Path, seed: int = 0) -> demos.Dataset:
    """QOPS demonstrations of target_set(name), noise seed `seed` (cached)."""
    path = cache / f'{name}_{seed}.npz'
    t0, new = time.perf_counter(), not path.exists()
    ds = cached_demos(path, target_set(name), seed)
    if new:
        log(f"QOPS demonstrations {name}: {len(ds.J)} plans in {time.perf_counter() - t0:.0f} s")
    return ds


def relative(Z: np.ndarray) -> np.ndarray:
    """XCSF inputs (B, 6) [q*, q, qdot] (normalised) -> [(q* - q) / 2, q, qdot], in [-1, 1]."""
    R = np.array(Z, dtype=np.float64)
    R[:, 0:2] = (Z[:, 0:2] - Z[:, 2:4]) / 2.0
    return R


class RelativePolicy:
    """policy(states (A, 6), episode_indices) -> activations (A, 6) of a model trained on
    relative(normalise_states(.)) inputs."""

    def __init__(self, model: XCSF):
        self.model = model

    def __call__(self, states: np.ndarray, episode_indices: np.ndarray) -> np.ndarray:
        Y, _ = self.model.predict(relative(normalise_states(states)))
        return np.clip(Y, 0.0, 1.0)


def score(model, test: TargetSet, rel: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """J and reached (draws, 121) on the test targets (model: an XCSF, or a RegionPolicy)."""
    policy = model if isinstance(model, RegionPolicy) else \
        RelativePolicy(model) if rel else XCSFPolicy(model)
    res = [run_episodes(policy, test.q, seed=s, noise_std=NOISE) for s in EVAL_SEEDS]
    return np.stack([r.J for r in res]), np.stack([r.reached for r in res])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2])
    ap.add_argument('--rows', nargs='+', default=list(ROWS), choices=list(ROWS))
    ap.add_argument('--out', type=Path, default=Path('results/dagger_study/ceiling'))
    ap.add_argument('--table', action='store_true', help='only rewrite OUT/table.md')
    a = ap.parse_args(argv)
    out_file = a.out / 'study.json'
    study = json.loads(out_file.read_text()) if out_file.exists() else {}
    if a.table:
        write_table(study, a.out / 'table.md')
        return 0
    (a.out / 'cache').mkdir(parents=True, exist_ok=True)
    test, red = test_targets(), reduced_indices(test_targets())
    qops = demonstrations('test', a.out / 'cache', seed=0)   # the reference (as demos_test)
    study['qops'] = {'full': float(qops.J.mean()), 'reduced': float(qops.J[red].mean())}
    for name in a.rows:
        tset, n, iters = ROWS[name]
        ds = demonstrations(tset, a.out / 'cache', seed=1 if tset == 'test' else 0)
        X, Y = normalise_states(ds.states), ds.actions
        if name in RELATIVE:
            X = relative(X)
        for seed in a.seeds:
            t0 = time.perf_counter()
            cfg = train_config({'train_iterations': iters, 'train_max_size': n,
                                'train_beta': 1.0})
            if name in REGIONS:
                k, margin = REGIONS[name]
                q_demo = ds.states[:, :2]
                masks = [in_cell(q_demo, c, k, margin) for c in range(k * k)]
                models = [XCSF(6, 6, cfg).fit(X[m], Y[m], rng=1000 * seed + c)
                          for c, m in enumerate(masks)]
                model, size = RegionPolicy(models, k), sum(int(m.pop.size) for m in models)
                samples = int(sum(m.sum() for m in masks))
            else:
                model = XCSF(6, 6, cfg).fit(X, Y, rng=seed)
                size, samples = int(model.pop.size), len(X)
            learn_s = time.perf_counter() - t0
            J, reached = score(model, test, rel=name in RELATIVE)
            row = {'targets': len(ds.J), 'N': n, 'iterations': iters, 'samples': samples,
                   'size': size, 'learn_s': round(learn_s, 1),
                   **({'cells': REGIONS[name][0] ** 2} if name in REGIONS else {}),
                   'full': float(J.mean()), 'reduced': float(J[:, red].mean()),
                   'reached': float(reached.mean())}
            row['full_pct'] = 100 * row['full'] / study['qops']['full']
            row['reduced_pct'] = 100 * row['reduced'] / study['qops']['reduced']
            study.setdefault(name, {})[str(seed)] = row
            log(f"{name} seed {seed}: {row}")
            a.out.mkdir(parents=True, exist_ok=True)
            out_file.write_text(json.dumps(study, indent=1))
            write_table(study, a.out / 'table.md')
    return 0


def write_table(study: dict, path: Path) -> None:
    """Markdown: per row its settings, the mean %QOPS over the seeds and each seed's."""
    q = study['qops']
    lines = [f"QOPS on the 121 test targets: full {q['full']:.2f} J, reduced {q['reduced']:.2f} J "
             f"(one draw). XCSF rows: J averaged over 3 noise draws (seeds {EVAL_SEEDS}); "
             "`python studies/imitation_ceiling.py`.", '',
             '| row | demonstrated targets | N | iterations | full %QOPS, mean (per seed) | '
             'reduced %QOPS, mean (per seed) | reached | learn s |',
             '|---|---|---|---|---|---|---|---|']
    for name in [k for k in ROWS if k in study]:
        runs = study[name]
        r0 = next(iter(runs.values()))
        per = lambda k: ' / '.join(f"{runs[s][k]:.0f}" for s in sorted(runs))  # noqa: E731
        mean = lambda k: np.mean([runs[s][k] for s in runs])  # noqa: E731
        per_cell = f"{r0['cells']} x " if 'cells' in r0 else ''
        lines.append(f"| {name} | {r0['targets']} | {per_cell}{r0['N']:,} | "
                     f"{per_cell}{r0['iterations']:,} | "
                     f"**{mean('full_pct'):.0f}%** ({per('full_pct')}) | "
                     f"**{mean('reduced_pct'):.0f}%** ({per('reduced_pct')}) | "
                     f"{100 * mean('reached'):.0f}% | {mean('learn_s'):.0f} |")
    path.write_text('\n'.join(lines) + '\n')


if __name__ == '__main__':
    sys.exit(main())
