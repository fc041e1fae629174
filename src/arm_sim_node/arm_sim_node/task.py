"""The reaching task: target sets, reach test, reward and discounted performance J.

DESIGN.md section 4, items 6-10. Performance (to maximise) of an episode:
r_h = beta g(x_{h+1}) - alpha ||u_h||^2, J = sum_h gamma^h r_h, with g = 1 when the
end-effector is within `reach_radius` of the target after step h; the episode ends there.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .plant import DEFAULT, ArmParams, forward_kinematics, inverse_kinematics


@dataclass(frozen=True)
class TaskParams:
    """Reward constants of section 3.1 (alpha = 200 dt, gamma = exp(-dt), beta = 40 gamma)."""

    dt: float = 0.002
    """Control step [s]."""
    horizon: int = 1000
    """H, steps per episode at most."""
    reach_radius: float = 0.01
    """d, reach threshold on the end-effector distance [m]."""
    alpha_per_dt: float = 200.0
    beta_per_gamma: float = 40.0

    @property
    def alpha(self) -> float:
        return self.alpha_per_dt * self.dt

    @property
    def gamma(self) -> float:
        return float(np.exp(-self.dt))

    @property
    def beta(self) -> float:
        return self.beta_per_gamma * self.gamma


TASK = TaskParams()

LEARNING_MEAN = (-0.059, 0.44)
"""Centre of the learning-target distribution [m]."""
LEARNING_SD = 0.1
REDUCED_RADIUS = 0.2
"""Test targets within this distance of LEARNING_MEAN form the reduced set [m]."""


@dataclass(frozen=True)
class TargetSet:
    """Targets in joint space q* (n, 2) [rad] and Cartesian space xy (n, 2) [m]."""

    name: str
    q: np.ndarray
    xy: np.ndarray

    def __len__(self) -> int:
        return len(self.q)


def test_targets(params: ArmParams = DEFAULT, n: int = 11) -> TargetSet:
    """The n x n grid over the joint box (q1 major), 121 targets by default."""
    g1 = np.linspace(params.q_min[0], params.q_max[0], n)
    g2 = np.linspace(params.q_min[1], params.q_max[1], n)
    q = np.stack(np.meshgrid(g1, g2, indexing='ij'), -1).reshape(-1, 2)
    return TargetSet('test', q, forward_kinematics(q, params))


def reachable_targets(name: str, n: int, draw: Callable[[], np.ndarray],
                      params: ArmParams = DEFAULT, max_draws: int = 1000) -> TargetSet:
    """The first n of the Cartesian candidates (k, 2) [m] of successive draw() calls that
    are reachable elbow-positive (q2 > 0) inside the joint box; raises after max_draws."""
    xy, q = [], []
    for _ in range(max_draws):
        if len(xy) >= n:
            break
        cand = draw()
        qc, ok = inverse_kinematics(cand, params)
        ok &= qc[:, 1] > 0
        xy.extend(cand[ok])
        q.extend(qc[ok])
    if len(xy) < n:
        raise ValueError(f"{name}: too few reachable targets in {max_draws} draws")
    return TargetSet(name, np.array(q[:n]), np.array(xy[:n]))


def learning_targets(seed: int = 0, n: int = 100, params: ArmParams = DEFAULT) -> TargetSet:
    """n Cartesian targets ~ N(LEARNING_MEAN, LEARNING_SD^2 I), rejection-sampled to those
    reachable elbow-positive inside the joint box; same seed, same targets."""
    rng = np.random.default_rng(seed)
    return reachable_targets('learning', n, lambda: rng.normal(LEARNING_MEAN, LEARNING_SD,
                                                               size=(n, 2)), params)


def reduced_indices(test: TargetSet, radius: float = REDUCED_RADIUS) -> np.ndarray:
    """Indices of the test targets within `radius` of the learning-target centre."""
    return np.flatnonzero(np.linalg.norm(test.xy - np.asarray(LEARNING_MEAN), axis=1) <= radius)


def targets_from_xy(xy: np.ndarray, params: ArmParams = DEFAULT) -> TargetSet:
    """Cartesian goals (n, 2) -> TargetSet (elbow-positive IK); raises if one is unreachable."""
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    q, ok = inverse_kinematics(xy, params)
    if not np.all(ok):
        raise ValueError(f"unreachable targets: {xy[~ok].tolist()}")
    return TargetSet('custom', q, xy)


def policy_state(q_target: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Policy input s = (q*, q, qdot), (B, 2), (B, 4) -> (B, 6)."""
    return np.concatenate([q_target, x], -1)


def discounted_return(effort: np.ndarray, reached_step: np.ndarray | None = None,
                      task: TaskParams = TASK) -> np.ndarray:
    """J of episodes from their per-step effort ||u_h||^2, (B, H) (zero-padded after the
    end), and the step h at which each reached (-1 or None: not reached) -> (B,)."""
    effort = np.atleast_2d(effort)
    disc = task.gamma ** np.arange(effort.shape[1])
    J = -task.alpha * effort @ disc
    if reached_step is not None:
        h = np.asarray(reached_step)
        J = J + np.where(h >= 0, task.beta * task.gamma ** np.maximum(h, 0), 0.0)
    return J
