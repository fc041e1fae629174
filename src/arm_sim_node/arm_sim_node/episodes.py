"""Batched episodes without ROS: a vector environment and a runner.

`ArmBatch` steps B reaching episodes at once (the simulator node serves it over topics);
finished episodes (reached, or at the horizon) leave the active set, so cost follows the
work left. `run_episodes` plays a policy to the end and returns J, reached, steps and,
optionally, trajectories.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .noise import episode_keys
from .plant import DEFAULT, ArmParams, batch_step_inplace, forward_kinematics, start_state
from .task import TASK, TaskParams

Policy = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""policy(states (A, 6) = (q*, q, qdot), episode indices (A,)) -> activations (A, 6)."""


@dataclass
class EpisodeResults:
    """Per-episode outcome, arrays of shape (B,)."""

    J: np.ndarray
    """Discounted performance."""
    reached: np.ndarray
    """True where the target was reached within the horizon."""
    steps: np.ndarray
    """Steps played (the reaching step + 1, or the horizon)."""
    final_distance: np.ndarray
    """End-effector distance to the target at the end [m]."""
    states: np.ndarray | None = None
    """(B, H+1, 6) policy states (q*, q, qdot), NaN after the end; only if recorded."""
    actions: np.ndarray | None = None
    """(B, H, 6) commanded activations (clipped), NaN after the end; only if recorded."""

    def summary(self, idx: np.ndarray | None = None) -> dict:
        """Mean, sd and fraction reached over the episodes idx (all by default)."""
        sel = slice(None) if idx is None else idx
        return {'mean': float(np.mean(self.J[sel])), 'sd': float(np.std(self.J[sel])),
                'reached': float(np.mean(self.reached[sel]))}


class ArmBatch:
    """B noisy reaching episodes stepped together (Gymnasium-style, batch-first).

    reset(q_targets, keys) starts B episodes from the start posture; step(u) takes the
    activations of the *active* episodes (A, 6) and advances them one step. Attributes
    `active` (A,) are the indices of the episodes still running, in increasing order."""

    def __init__(self, params: ArmParams = DEFAULT, task: TaskParams = TASK,
                 noise_std: float = 0.02, horizon: int | None = None):
        if noise_std < 0 or not np.isfinite(noise_std):
            raise ValueError(f"noise_std must be finite and >= 0, got {noise_std}")
        self.params, self.task, self.noise_std = params, task, float(noise_std)
        self.horizon = int(task.horizon if horizon is None else horizon)
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        self._pvec = params.as_vector()
        self.reset(np.zeros((0, 2)), np.zeros(0, dtype=np.uint64))

    def reset(self, q_targets: np.ndarray, keys: np.ndarray | None = None,
              seed: int = 0) -> np.ndarray:
        """Start B episodes toward joint targets (B, 2); keys (B,) uint64 noise keys
        (default: episode_keys(seed, arange(B))). Returns the start states (B, 6)."""
        q_targets = np.ascontiguousarray(q_targets, dtype=float).reshape(-1, 2)
        n = len(q_targets)
        self.keys = episode_keys(seed, np.arange(n)) if keys is None else \
            np.ascontiguousarray(keys, dtype=np.uint64)
        if self.keys.shape != (n,):
            raise ValueError(f"need {n} noise keys, got shape {self.keys.shape}")
        self.q_targets = q_targets
        self.targets_xy = np.ascontiguousarray(forward_kinematics(q_targets, self.params))
        self._x = start_state(n, self.params)
        self.t = 0
        self._J = np.zeros(n)
        self._reached = np.zeros(n, dtype=bool)
        self._steps = np.zeros(n, dtype=np.int64)
        self._distance = np.linalg.norm(forward_kinematics(self._x[:, :2], self.params)
                                        - self.targets_xy, axis=1)
        self.active = np.arange(n)
        # compact arrays of the active episodes; the full ones are synced lazily (_flush)
        self._xa = self._x.copy()
        self._ka, self._ta, self._qa = self.keys, self.targets_xy, q_targets
        self._Ja, self._da = np.zeros(n), self._distance.copy()
        self._effort, self._tt = np.empty(n), np.zeros(n, dtype=np.int64)
        self._dirty = False
        return self.states()

    def _flush(self) -> None:
        if self._dirty:
            a = self.active
            self._x[a], self._J[a], self._distance[a] = self._xa, self._Ja, self._da
            self._steps[a] = self.t
            self._dirty = False

    # full (B,) / (B, 4) views of every episode, current after each step
    @property
    def x(self) -> np.ndarray:
        """Plant states (B, 4) of all episodes (finished ones frozen at their end)."""
        self._flush()
        return self._x

    @property
    def J(self) -> np.ndarray:
        self._flush()
        return self._J

    @property
    def reached(self) -> np.ndarray:
        return self._reached

    @property
    def steps(self) -> np.ndarray:
        self._flush()
        return self._steps

    @property
    def distance(self) -> np.ndarray:
        self._flush()
        return self._distance

    @property
    def done(self) -> bool:
        return len(self.active) == 0

    def states(self, which: str = 'active') -> np.ndarray:
        """Policy states (q*, q, qdot): of the active episodes (A, 6), or 'all' (B, 6)."""
        if which == 'all':
            return np.concatenate([self.q_targets, self.x], 1)
        return np.concatenate([self._qa, self._xa], 1)

    def step(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance the active episodes by one step with activations u (A, 6).

        Returns (indices of the episodes stepped (A,), their finished flags (A,))."""
        a = self.active
        u = np.ascontiguousarray(u, dtype=float)
        if u.shape != (len(a), 6):
            raise ValueError(f"expected activations of shape ({len(a)}, 6), got {u.shape}")
        if not np.isfinite(u).all():
            raise ValueError("activations must be finite")
        self._tt.fill(self.t)
        batch_step_inplace(self._xa, u, self._ka, self._tt, self._ta, self._pvec,
                           self.noise_std, self._effort, self._da)
        disc = self.task.gamma ** self.t
        self._effort *= -self.task.alpha * disc
        self._Ja += self._effort
        hit = self._da <= self.task.reach_radius
        self.t += 1
        self._dirty = True
        fin = hit if self.t < self.horizon else np.ones(len(a), dtype=bool)
        if fin.any():
            self._Ja[hit] += self.task.beta * disc
            self._flush()
            self._reached[a[hit]] = True
            keep = ~fin
            self.active = a[keep]
            self._xa = np.ascontiguousarray(self._xa[keep])
            self._ka, self._ta, self._qa = self._ka[keep], self._ta[keep], self._qa[keep]
            self._Ja, self._da = self._Ja[keep], self._da[keep]
            self._effort, self._tt = self._effort[keep], self._tt[keep]
        return a, fin

    def results(self) -> EpisodeResults:
        return EpisodeResults(self.J.copy(), self.reached.copy(), self.steps.copy(),
                              self.distance.copy())


def run_episodes(policy: Policy, q_targets: np.ndarray, *, seed: int = 0,
                 keys: np.ndarray | None = None, noise_std: float = 0.02,
                 horizon: int | None = None, params: ArmParams = DEFAULT,
                 task: TaskParams = TASK, record: bool = False) -> EpisodeResults:
    """Play `policy` on B episodes toward q_targets (B, 2) until all end.

    Same seed (or keys), same result, however the episodes are batched."""
    env = ArmBatch(params, task, noise_std, horizon)
    s = env.reset(q_targets, keys, seed)
    B, H = len(env.q_targets), env.horizon
    if record:
        S = np.full((B, H + 1, 6), np.nan)
        U = np.full((B, H, 6), np.nan)
        S[:, 0] = s
    while not env.done:
        u = np.asarray(policy(s, env.active), dtype=float)
        idx, _ = env.step(u)
        if record:
            U[idx, env.t - 1] = np.clip(u, 0.0, 1.0)
            S[idx, env.t] = np.concatenate([env.q_targets[idx], env.x[idx]], 1)
        s = env.states()
    res = env.results()
    if record:
        res.states, res.actions = S, U
    return res
