"""QOPS demonstrations: a versioned .npz schema (no pickle) and their generation.

Schema `qops_demonstrations`, version 1 (one file per target set). n steps, E episodes:

| key | shape, dtype | meaning |
|---|---|---|
| schema | () str | 'qops_demonstrations' |
| schema_version | () int64 | 1 |
| metadata | () str | JSON: target_set, seed, noise_std, horizon, planner settings, created_by, created_utc, ... |
| states | (n, 6) float64 | s_h = (q*1, q*2, q1, q2, qdot1, qdot2) before step h [rad, rad/s] |
| actions | (n, 6) float64 | u_h in [0, 1] (muscle order of Appendix A), applied at step h |
| rewards | (n,) float64 | r_h = beta g(x_{h+1}) - alpha ||u_h||^2 (undiscounted) |
| done | (n,) bool | True on the last step of each episode (reached or horizon) |
| episode | (n,) int64 | episode index 0..E-1 of the step (episode-major, steps in order) |
| t | (n,) int64 | step index h within its episode |
| target_q | (E, 2) float64 | joint target q* [rad] |
| target_xy | (E, 2) float64 | Cartesian target fk(q*) [m] |
| J | (E,) float64 | discounted performance of the episode |
| reached | (E,) bool | reached within the reach radius |
| steps | (E,) int64 | steps of the episode (= its rows in the step arrays) |
| final_distance | (E,) float64 | end-effector distance to the target at the end [m] |

`load` opens with allow_pickle=False and raises ValueError with the reason for a file that
is truncated, not an npz, of another schema or version, or inconsistent.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from arm_sim_node.noise import episode_keys
from arm_sim_node.task import TASK, TargetSet, TaskParams

from .npz_file import read_npz, write_npz

SCHEMA = 'qops_demonstrations'
SCHEMA_VERSION = 1
STEP_KEYS = {'states': ((6,), np.float64), 'actions': ((6,), np.float64),
             'rewards': ((), np.float64), 'done': ((), np.bool_), 'episode': ((), np.int64),
             't': ((), np.int64)}
EPISODE_KEYS = {'target_q': ((2,), np.float64), 'target_xy': ((2,), np.float64),
                'J': ((), np.float64), 'reached': ((), np.bool_), 'steps': ((), np.int64),
                'final_distance': ((), np.float64)}


@dataclass
class Dataset:
    """In-memory demonstrations (fields as in the module's schema table)."""

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    done: np.ndarray
    episode: np.ndarray
    t: np.ndarray
    target_q: np.ndarray
    target_xy: np.ndarray
    J: np.ndarray
    reached: np.ndarray
    steps: np.ndarray
    final_distance: np.ndarray
    metadata: dict

    @property
    def n_steps(self) -> int:
        return len(self.states)

    @property
    def n_episodes(self) -> int:
        return len(self.J)

    def summary(self, idx: np.ndarray | None = None) -> dict:
        sel = slice(None) if idx is None else idx
        return {'mean': float(np.mean(self.J[sel])), 'sd': float(np.std(self.J[sel])),
                'reached': float(np.mean(self.reached[sel]))}

    def take(self, episodes: np.ndarray) -> 'Dataset':
        """The dataset of the given episodes (K,) (indices into this one's; repeats allowed,
        e.g. to weight some episodes k times in training), in that order, renumbered 0..K-1."""
        episodes = np.asarray(episodes, dtype=np.int64).ravel()
        if episodes.size and not (0 <= episodes.min() and episodes.max() < self.n_episodes):
            raise ValueError(f"episodes must be in 0..{self.n_episodes - 1}")
        start = np.cumsum(self.steps) - self.steps         # first row of each (episode-major)
        n = self.steps[episodes]
        rows = np.repeat(start[episodes] - np.cumsum(n) + n, n) + np.arange(n.sum())
        return Dataset(**{k: getattr(self, k)[rows] for k in STEP_KEYS if k != 'episode'},
                       episode=np.repeat(np.arange(episodes.size), n),
                       **{k: getattr(self, k)[episodes] for k in EPISODE_KEYS},
                       metadata=dict(self.metadata))

    @classmethod
    def from_padded(cls, states: np.ndarray, actions: np.ndarray, steps: np.ndarray,
                    target_q: np.ndarray, target_xy: np.ndarray, J: np.ndarray,
                    reached: np.ndarray, final_distance: np.ndarray, metadata: dict,
                    task: TaskParams = TASK) -> 'Dataset':
        """From padded trajectories: states (E, >=H, 6), actions (E, >=H, 6), rows beyond
        steps[e] ignored; rewards and done are derived from actions, reached and steps."""
        steps = np.asarray(steps, dtype=np.int64)
        E = len(steps)
        H = int(steps.max()) if E else 0
        valid = np.arange(H)[None, :] < steps[:, None]
        ep, tt = np.nonzero(valid)
        S = np.asarray(states)[:, :H][valid]
        A = np.asarray(actions)[:, :H][valid]
        done = tt == steps[ep] - 1
        rew = -task.alpha * np.sum(A ** 2, 1) + np.where(done & np.asarray(reached)[ep],
                                                           task.beta, 0.0)
        return cls(states=np.ascontiguousarray(S, float), actions=np.ascontiguousarray(A, float),
                   rewards=rew, done=done, episode=ep.astype(np.int64), t=tt.astype(np.int64),
                   target_q=np.asarray(target_q, float), target_xy=np.asarray(target_xy, float),
                   J=np.asarray(J, float), reached=np.asarray(reached, bool), steps=steps,
                   final_distance=np.asarray(final_distance, float), metadata=dict(metadata))


def save(path: str | Path, ds: Dataset) -> Path:
    """Write ds atomically (temporary file + rename) as a schema-v1 .npz; returns the path."""
    path = Path(path)
    _validate(ds)
    arrays = {k: getattr(ds, k) for k in (*STEP_KEYS, *EPISODE_KEYS)}
    meta = dict(ds.metadata)
    meta.setdefault('created_utc', time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()))
    return write_npz(path, SCHEMA, SCHEMA_VERSION, meta, **arrays)


def load(path: str | Path) -> Dataset:
    """Read and validate a schema-v1 dataset; ValueError (with the reason) otherwise."""
    path = Path(path)
    data = read_npz(path, SCHEMA, SCHEMA_VERSION, 'demonstrations')
    missing = [k for k in (*STEP_KEYS, *EPISODE_KEYS) if k not in data]
    if missing:
        raise ValueError(f"{path}: missing arrays {missing}")
    meta = data['metadata']
    ds = Dataset(**{k: data[k] for k in (*STEP_KEYS, *EPISODE_KEYS)}, metadata=meta)
    try:
        _validate(ds)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from e
    return ds


def _validate(ds: Dataset) -> None:
    n, E = len(ds.states), len(ds.J)
    for keys, rows in ((STEP_KEYS, n), (EPISODE_KEYS, E)):
        for k, (shape, dtype) in keys.items():
            a = getattr(ds, k)
            if not isinstance(a, np.ndarray) or a.shape != (rows, *shape):
                raise ValueError(f"array {k!r} has shape {getattr(a, 'shape', None)}, "
                                 f"expected {(rows, *shape)}")
            if a.dtype != dtype:
                raise ValueError(f"array {k!r} has dtype {a.dtype}, expected {np.dtype(dtype)}")
            if a.dtype.kind == 'f' and not np.all(np.isfinite(a)):
                raise ValueError(f"array {k!r} has NaN or infinite values")
    if np.any(ds.actions < 0) or np.any(ds.actions > 1):
        raise ValueError("actions outside [0, 1]")
    if np.any(ds.steps < 1) or int(ds.steps.sum()) != n:
        raise ValueError(f"episode steps sum to {int(ds.steps.sum())}, file has {n} step rows")
    expect_ep = np.repeat(np.arange(E), ds.steps)
    if not np.array_equal(ds.episode, expect_ep):
        raise ValueError("episode index column is not episode-major 0..E-1 matching steps")
    starts = np.concatenate([[0], np.cumsum(ds.steps)[:-1]]).astype(np.int64)
    if not np.array_equal(ds.t, np.arange(n) - np.repeat(starts, ds.steps)):
        raise ValueError("step index column t is not 0..steps-1 within each episode")
    if int(ds.done.sum()) != E or not np.all(ds.done[starts + ds.steps - 1]):
        raise ValueError("done must be True exactly on the last step of each episode")
    if not isinstance(ds.metadata, dict):
        raise ValueError("metadata must be a JSON object")


def generate_demonstrations(targets: TargetSet, seed: int = 0, noise_std: float = 0.02,
                            settings=None, horizon: int | None = None,
                            task: TaskParams = TASK, repeats: int = 1) -> Dataset:
    """Plan and execute QOPS in-process (no ROS) for a target set; returns the dataset
    (every step recorded).

    Each target is planned once and executed `repeats` times under independent episode
    noise: episode e = r E + i (repeat r of target i, E targets) has the noise keys
    episode_keys(seed, e), so repeats=1 is the plain one-episode-per-target set and the
    first E episodes of any repeats are that set. With noise_std above the task's
    (e.g. 0.1, DART-style exploration) the feedback law's actions are recorded in states
    off the nominal path: demonstrations of how QOPS recovers."""
    from .execute import execute
    from .planner import PlannerSettings, plan
    settings = PlannerSettings() if settings is None else settings
    repeats = int(repeats)
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    E = len(targets.q)
    t0 = time.perf_counter()
    plans = plan(targets.xy, settings=settings, task=task)
    t_plan = time.perf_counter() - t0
    rows = np.tile(np.arange(E), repeats)
    q, xy = targets.q[rows], targets.xy[rows]
    res, pol = execute(plans.take(rows), q, keys=episode_keys(seed, np.arange(E * repeats)),
                       noise_std=noise_std, horizon=horizon, settings=settings, record=True,
                       task=task)
    meta = {'target_set': targets.name, 'seed': int(seed), 'noise_std': float(noise_std),
            'horizon': int(task.horizon if horizon is None else horizon),
            'repeats': repeats, 'planner': settings.as_dict(), 'plan_durations': plans.N.tolist(),
            'replans': pol.replans.tolist(), 'plan_s': round(t_plan, 3),
            'noise_keys': 'arm_sim_node.noise.episode_keys(seed, r * targets + target index)',
            'created_by': 'qops_node.dataset.generate_demonstrations (in-process)'}
    return Dataset.from_padded(res.states, res.actions, res.steps, q, xy, res.J,
                               res.reached, res.final_distance, meta, task)
