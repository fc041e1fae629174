"""ROS-free state machines behind the arm_sim node: one live arm, and batch sessions.

`SingleArm` is the arm a controller drives over topics: it always has a state (it runs,
episode or not, like a real arm); `reset()` starts an episode from the start posture
toward the current goal, played as an `ArmBatch` of one, so a single episode and a batch
episode share one code path and the same noise (episode keys = episode_keys(seed, id)).
`BatchSession` plays the B episodes of one batch request in lock-step (batch_protocol.py).
`LatencyStats` keeps the lateness of real-time steps.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .batch_protocol import COMMAND_FIELDS, REQUEST_FIELDS, REQUEST_MIN_FIELDS, request_keys
from .episodes import ArmBatch
from .noise import episode_keys
from .plant import DEFAULT, ArmParams, batch_step_inplace, forward_kinematics, start_state
from .task import TASK, TaskParams, targets_from_xy

FREE_RUN_ID = 2 ** 62
"""Noise-key id of the arm's steps outside any episode."""
MAX_BATCH = 1_000_000
"""Largest batch request accepted (rows)."""


def validate_command(u) -> tuple[np.ndarray, int]:
    """A single-arm command: 6 finite values -> (u clipped to [0, 1] (6,), number clipped).

    Raises ValueError (wrong length, NaN or infinite values)."""
    a = np.asarray(u, dtype=float).ravel()
    if a.size != 6:
        raise ValueError(f"muscle activation needs 6 values, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"muscle activation has NaN/inf values: {a.tolist()}")
    n = int(np.count_nonzero((a < 0.0) | (a > 1.0)))
    return np.clip(a, 0.0, 1.0), n


def validate_goal(x: float, y: float, params: ArmParams = DEFAULT) -> np.ndarray:
    """Cartesian goal [m] -> joint target q* (2,) (elbow-positive IK); raises ValueError
    if not finite or not reachable inside the joint box."""
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"goal must be finite, got ({x}, {y})")
    try:
        return targets_from_xy([[x, y]], params).q[0]
    except ValueError:
        raise ValueError(f"goal ({x:.4f}, {y:.4f}) m is not reachable inside the joint box") from None


@dataclass
class EpisodeConfig:
    """What an episode is played with (node parameters at reset time)."""

    seed: int = 0
    noise_std: float = 0.02
    horizon: int = 1000


class SingleArm:
    """The live arm: state x (4,) = (q1, q2, qdot1, qdot2), simulated time, optional episode."""

    def __init__(self, params: ArmParams = DEFAULT, task: TaskParams = TASK):
        self.params, self.task = params, task
        self._pvec = params.as_vector()
        self.x = start_state(1, params)          # (1, 4)
        self.sim_steps = 0                        # steps since start-up (the clock)
        self.goal_xy: np.ndarray | None = None    # (2,) [m]
        self.goal_q: np.ndarray | None = None     # (2,) [rad]
        self.env: ArmBatch | None = None
        self.episode_id = -1                      # id of the current / last episode
        self.episode_info: dict = {}
        self.last_result: dict | None = None
        self.free_cfg = EpisodeConfig()
        self._effort, self._dist = np.empty(1), np.empty(1)

    @property
    def sim_time(self) -> float:
        """Simulated time since start-up [s]."""
        return self.sim_steps * self.params.dt

    @property
    def in_episode(self) -> bool:
        return self.env is not None

    def set_goal(self, x: float, y: float) -> np.ndarray:
        """Validate and store the goal used by the next reset; returns q* (2,)."""
        q = validate_goal(float(x), float(y), self.params)
        self.goal_xy, self.goal_q = np.array([x, y], dtype=float), q
        return q

    def reset(self, cfg: EpisodeConfig) -> dict:
        """New episode (id = previous + 1) from the start posture toward the current goal."""
        if self.goal_q is None:
            raise ValueError("no goal: publish one on arm/goal (or set goal_x, goal_y) first")
        self.episode_id += 1
        env = ArmBatch(self.params, self.task, cfg.noise_std, cfg.horizon)
        env.reset(self.goal_q[None], episode_keys(cfg.seed, [self.episode_id]))
        self.env, self.x = env, env.x.copy()
        self.free_cfg = cfg
        self.episode_info = {'episode': self.episode_id, 'goal': self.goal_xy.tolist(),
                             'q_target': self.goal_q.tolist(), 'seed': cfg.seed,
                             'noise_std': cfg.noise_std, 'horizon': env.horizon,
                             'start_time': self.sim_time}
        return dict(self.episode_info)

    def abort(self) -> None:
        """Drop the current episode (the arm keeps its state)."""
        self.env = None

    def step(self, u: np.ndarray) -> dict | None:
        """One step with activations u (6,) (already validated); returns the episode
        result dict when this step ended the episode, else None."""
        self.sim_steps += 1
        if self.env is None:   # free-running arm: noise keyed by the step count
            key = episode_keys(self.free_cfg.seed, [FREE_RUN_ID])
            tgt = np.zeros((1, 2)) if self.goal_xy is None else self.goal_xy[None]
            batch_step_inplace(self.x, np.ascontiguousarray(u, dtype=float).reshape(1, 6), key,
                               np.array([self.sim_steps], np.int64), tgt, self._pvec,
                               self.free_cfg.noise_std, self._effort, self._dist)
            return None
        env = self.env
        _, fin = env.step(np.asarray(u, dtype=float).reshape(1, 6))
        self.x = env.x.copy()
        if not fin[0]:
            return None
        r = env.results()
        self.last_result = {**self.episode_info, 'J': float(r.J[0]), 'reached': bool(r.reached[0]),
                            'steps': int(r.steps[0]), 'final_distance': float(r.final_distance[0]),
                            'end_time': self.sim_time}
        self.env = None
        return dict(self.last_result)

    @property
    def episode_t(self) -> int:
        """Step index within the current episode (0 at reset), -1 outside episodes."""
        return -1 if self.env is None else self.env.t

    def end_effector(self) -> np.ndarray:
        return forward_kinematics(self.x[0, :2], self.params)


class BatchSession:
    """B episodes of one batch request, stepped in lock-step (see batch_protocol.py).

    request: (B, 4) table (episode, seed, q_target1, q_target2) with unique episode ids
    and joint targets inside the joint box. Rows are kept sorted by episode id."""

    def __init__(self, request: np.ndarray, cfg: EpisodeConfig, params: ArmParams = DEFAULT,
                 task: TaskParams = TASK):
        req = np.asarray(request, dtype=float)
        if req.ndim != 2 or not REQUEST_MIN_FIELDS <= req.shape[1] <= len(REQUEST_FIELDS):
            raise ValueError(f"request must be (B, {REQUEST_MIN_FIELDS} or "
                             f"{len(REQUEST_FIELDS)}), got {req.shape}")
        if not 0 < len(req) <= MAX_BATCH:
            raise ValueError(f"request must have 1..{MAX_BATCH} rows, got {len(req)}")
        order = np.argsort(req[:, 0], kind='stable')
        req = req[order]
        ids, seeds = req[:, 0].astype(np.int64), req[:, 1]
        if np.any(ids[1:] == ids[:-1]):
            raise ValueError("episode ids of a request must be unique")
        noise = req[:, 4] if req.shape[1] > 4 else req[:, 0]
        for name, v in (('seeds', seeds), ('noise ids', noise)):
            if np.any(v < 0) or np.any(v != np.floor(v)) or np.any(v >= 2 ** 53):
                raise ValueError(f"{name} must be non-negative integers below 2**53")
        q = req[:, 2:4]
        lo, hi = np.asarray(params.q_min), np.asarray(params.q_max)
        if np.any((q < lo) | (q > hi)):
            raise ValueError(f"joint targets must lie in the joint box {params.q_min}..{params.q_max}")
        self.ids, self.seeds = ids, seeds.astype(np.int64)
        self.env = ArmBatch(params, task, cfg.noise_std, cfg.horizon)
        self.env.reset(q, request_keys(req))
        self.cfg = cfg
        self._new_step()

    def _new_step(self) -> None:
        n = len(self.env.active)
        self.u = np.zeros((n, 6))
        self.have = np.zeros(n, dtype=bool)
        self.active_ids = self.ids[self.env.active]

    @property
    def t(self) -> int:
        return self.env.t

    @property
    def done(self) -> bool:
        return self.env.done

    @property
    def ready(self) -> bool:
        """A command for every active episode at the current step has arrived."""
        return bool(self.have.all()) and not self.done

    def states_table(self) -> np.ndarray:
        """(A, 8) rows of STATE_FIELDS for the active episodes."""
        s = self.env.states()
        return np.column_stack([self.active_ids.astype(float), np.full(len(s), float(self.t)), s])

    def add_commands(self, table: np.ndarray) -> tuple[int, int, int]:
        """Take command rows (r, 8) (COMMAND_FIELDS, validated finite). Rows for an active
        episode at the current step are kept (u clipped to [0, 1]; a later row for the
        same episode wins); the others are ignored. Returns (accepted, ignored, clipped)."""
        tab = np.asarray(table, dtype=float).reshape(-1, len(COMMAND_FIELDS))
        if len(tab) == 0 or len(self.active_ids) == 0:
            return 0, len(tab), 0
        ids = tab[:, 0].astype(np.int64)
        pos = np.minimum(np.searchsorted(self.active_ids, ids), len(self.active_ids) - 1)
        ok = (self.active_ids[pos] == ids) & (tab[:, 1] == self.t)
        u = tab[ok, 2:]
        clipped = int(np.count_nonzero(np.any((u < 0.0) | (u > 1.0), axis=1)))
        self.u[pos[ok]] = np.clip(u, 0.0, 1.0)
        self.have[pos[ok]] = True
        n_ok = int(np.count_nonzero(ok))
        return n_ok, len(tab) - n_ok, clipped

    def step(self) -> int:
        """Advance every active episode one step; returns how many finished."""
        _, fin = self.env.step(self.u)
        self._new_step()
        return int(np.count_nonzero(fin))

    def result_table(self) -> np.ndarray:
        """(B, 5) rows of RESULT_FIELDS, sorted by episode id."""
        r = self.env.results()
        return np.column_stack([self.ids.astype(float), r.J, r.reached.astype(float),
                                r.steps.astype(float), r.final_distance])

    def summary(self) -> dict:
        r = self.env.results()
        return {'batch': True, 'episodes': int(len(self.ids)), 'J_mean': float(np.mean(r.J)),
                'J_sd': float(np.std(r.J)), 'reached': float(np.mean(r.reached)),
                'steps_total': int(np.sum(r.steps)), 'horizon': self.env.horizon,
                'noise_std': self.cfg.noise_std}


class LatencyStats:
    """Lateness of scheduled steps [s] over a sliding window, plus missed-step counts."""

    def __init__(self, window: int = 5000):
        self.buf = np.zeros(window)
        self.n = 0
        self.missed = 0

    def add(self, lateness_s: float) -> None:
        self.buf[self.n % len(self.buf)] = lateness_s
        self.n += 1

    def summary(self) -> dict:
        k = min(self.n, len(self.buf))
        if k == 0:
            return {'window': 0, 'missed_steps': self.missed}
        w = self.buf[:k] * 1e3
        return {'window': k, 'missed_steps': self.missed,
                'lateness_ms_p50': float(np.percentile(w, 50)),
                'lateness_ms_p99': float(np.percentile(w, 99)), 'lateness_ms_max': float(w.max())}
