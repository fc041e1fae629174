"""ROS-free logic of the qops node: single-arm controller, batch controller, batch recorder.

`ArmController` turns (goal, measured state, stamp) into a command, or asks for a plan:
plans are indexed by simulated time since the state they start from, so the same code
runs in real time and in lock-step. `BatchController` answers batch-state tables with
command tables (batch_protocol.py) from one plan per episode id. `Recorder` collects the
(state, action) rows of a batch and its results into a `Dataset`.
"""
from __future__ import annotations

import math
import threading

import numpy as np

from arm_sim_node.batch_protocol import COMMAND_FIELDS, RESULT_FIELDS, STATE_FIELDS
from arm_sim_node.plant import DEFAULT, ArmParams, step
from arm_sim_node.task import TASK, TargetSet, TaskParams, targets_from_xy

from .dataset import Dataset
from .execute import FeedbackPolicy
from .planner import Plans, PlannerSettings

assert STATE_FIELDS[:2] == ('episode', 't') and COMMAND_FIELDS[:2] == ('episode', 't')
assert RESULT_FIELDS == ('episode', 'J', 'reached', 'steps', 'final_distance')


def _far(x, ref, d: float) -> bool:
    """A joint angle of x more than d [rad] from ref's."""
    return abs(x[0] - ref[0]) > d or abs(x[1] - ref[1]) > d


class ArmController:
    """One arm, one goal. `update(x, stamp)` -> (u (6,) or None, replan reason or None).

    u is the feedback law of the current plan at the state's time index (after its last
    step: a terminal holding law around its final state; zero activation where the arm
    is more than replan_deviation off the plan, until a new plan comes); None: send nothing (no
    goal, goal reached, or no plan yet: the arm holds its last command). A plan made
    ahead of a running arm takes over at its start time (`set_plan`)."""

    def __init__(self, replan_deviation: float = 0.3, params: ArmParams = DEFAULT,
                 task: TaskParams = TASK):
        self.replan_deviation = float(replan_deviation)
        self.q_start = np.asarray(params.q_start, dtype=float)
        self.params, self.task = params, task
        self.goal_xy: np.ndarray | None = None
        self.plan: Plans | None = None
        self.t0 = 0.0
        self.next: tuple[Plans, float] | None = None
        self.reached = False
        self.epoch = 0
        """Incremented by a new goal or a reset: plans of an older epoch are stale."""
        self.goal_epoch = 0
        """Incremented by a new goal only."""
        self.start_plan: Plans | None = None
        """Plan of the current goal from the start posture, installed at once on a reset."""
        self.last_x: np.ndarray | None = None
        self.last_stamp = -np.inf

    def set_goal(self, x: float, y: float) -> np.ndarray:
        """New goal [m] (validated reachable in the joint box); returns its q* (2,)."""
        q = targets_from_xy([[x, y]], self.params).q[0]
        self.goal_xy, self.plan, self.next, self.reached = np.array([x, y], float), None, None, False
        self.epoch += 1
        self.goal_epoch += 1
        self.start_plan = None
        return q

    def set_start_plan(self, plan: Plans, goal_epoch: int) -> None:
        """Plan from the start posture for the goal of `goal_epoch` (ignored if stale)."""
        if goal_epoch != self.goal_epoch:
            return
        self.start_plan = plan
        x = self.last_x
        if self.plan is None and self.next is None and x is not None and self._at_start(x):
            self.plan, self.t0 = plan, self.last_stamp   # reset before the plan was ready

    def _at_start(self, x) -> bool:
        """Near rest at the start posture (where the start plan applies)."""
        return not _far(x, self.q_start, 0.05) and abs(x[2]) < 2.0 and abs(x[3]) < 2.0

    def set_plan(self, plan: Plans, stamp: float) -> None:
        """Plan (of one target) from the state at time `stamp` [s] (measured, or predicted
        ahead); it replaces the current plan from that time on."""
        if self.plan is None or stamp <= self.last_stamp:
            self.plan, self.t0, self.next = plan, float(stamp), None
        else:
            self.next = (plan, float(stamp))

    def command(self, x: np.ndarray, t: int) -> np.ndarray | None:
        """Feedback law of the current plan at step t (None before it starts / no plan)."""
        if self.plan is None or t < 0:
            return None
        P, N = self.plan, int(self.plan.N[0])
        h, ref = (t, P.X[0, t]) if t < N else (N - 1, P.X[0, N])
        if _far(x, ref, self.replan_deviation):
            return np.zeros(6)   # far off the plan its (stiff) gains saturate: relax instead
        u = P.U[0, h] + P.K[0, h] @ (x - ref)
        return np.minimum(np.maximum(u, 0.0), 1.0)

    def predict(self, x: np.ndarray, stamp: float, steps: int, u_hold: np.ndarray) -> np.ndarray:
        """State (4,) `steps` deterministic plant steps after (x, stamp) under the current
        plan's law (or u_hold (6,) where it gives none)."""
        xs = np.asarray(x, dtype=float)
        t = int(round((stamp - self.t0) / self.params.dt))
        for k in range(int(steps)):   # a loop in time (one arm), not over a batch
            u = self.command(xs, t + k)
            u = u_hold if u is None else u
            xs = step(xs[None], np.asarray(u, dtype=float)[None], 0.0, self.params)[0]
        return xs

    def distance(self, x: np.ndarray) -> float:
        """End-effector distance to the goal [m] (scalar math: this runs every step)."""
        l1, l2, q1, q12 = self.params.l1, self.params.l2, float(x[0]), float(x[0] + x[1])
        return math.hypot(l1 * math.cos(q1) + l2 * math.cos(q12) - self.goal_xy[0],
                          l1 * math.sin(q1) + l2 * math.sin(q12) - self.goal_xy[1])

    def update(self, x: np.ndarray, stamp: float) -> tuple[np.ndarray | None, str | None]:
        x = np.asarray(x, dtype=float)
        # a reset: the arm is suddenly near rest in the start posture, where its previous
        # state and velocity could not have carried it (a real-time arm may have moved a
        # few steps since the reset)
        qs, lx = self.q_start, self.last_x
        jumped = False
        if lx is not None and abs(x[0] - qs[0]) < 0.1 and abs(x[1] - qs[1]) < 0.1 \
                and abs(x[2]) < 10.0 and abs(x[3]) < 10.0:
            gap = max(float(stamp) - self.last_stamp, 0.0)
            jumped = _far(x, (lx[0] + gap * lx[2], lx[1] + gap * lx[3]), 0.1)
        self.last_x, self.last_stamp = x, float(stamp)
        if self.goal_xy is None:
            return None, None
        if jumped:   # the arm was reset: start over from here
            self.reached, self.plan, self.next = False, None, None
            self.epoch += 1
            if self.start_plan is not None:   # planned in advance: no planning delay
                self.plan, self.t0 = self.start_plan, float(stamp)
        if self.reached:
            return None, None
        if self.distance(x) <= self.task.reach_radius:
            self.reached = True
            return None, None
        if self.next is not None and stamp >= self.next[1] - 0.5 * self.params.dt:
            (self.plan, self.t0), self.next = self.next, None
        if self.plan is None and self.start_plan is not None and self._at_start(x):
            self.plan, self.t0 = self.start_plan, float(stamp)
        if self.plan is None:
            return None, 'new goal or reset'
        t = int(round((stamp - self.t0) / self.params.dt))
        u = self.command(x, t)
        if t >= int(self.plan.N[0]):
            return u, 'plan ended before reaching'
        if t >= 0:
            ref = self.plan.X[0, t]
            if _far(x, ref, self.replan_deviation):
                return u, (f'deviation from the plan > {self.replan_deviation} rad at step {t}: '
                           f'q {np.round(x[:2], 3).tolist()} vs {np.round(ref[:2], 3).tolist()}')
        return u, None


class BatchController:
    """Commands for batch episodes: episode id -> its plan (groups of ids planned together)."""

    def __init__(self, settings: PlannerSettings, horizon: int = TASK.horizon):
        self.settings, self.horizon = settings, int(horizon)
        self.groups: list[list] = []   # [sorted ids (B,), FeedbackPolicy, alive (B,) bool]

    def add(self, ids: np.ndarray, plans: Plans) -> None:
        """Plans for episode ids (B,) (plans[i] for ids[i]); replaces older plans of these ids."""
        ids = np.asarray(ids, dtype=np.int64)
        self.forget(ids)
        order = np.argsort(ids)
        sub = plans.take(order)
        self.groups.append([ids[order], FeedbackPolicy(sub, self.horizon, self.settings),
                            np.ones(len(ids), dtype=bool)])

    def forget(self, ids: np.ndarray) -> None:
        """Drop the plans of finished episodes (a group goes once all its ids are gone)."""
        ids = np.asarray(ids, dtype=np.int64)
        for g in self.groups:
            g[2] &= ~np.isin(g[0], ids)
        self.groups = [g for g in self.groups if g[2].any()]

    def _locate(self, ids: np.ndarray):
        """[(rows of ids, indices in the group's policy, policy)], mask of known ids."""
        out = []
        known = np.zeros(len(ids), dtype=bool)
        for gids, pol, alive in self.groups:
            pos = np.minimum(np.searchsorted(gids, ids), len(gids) - 1)
            hit = (gids[pos] == ids) & alive[pos] & ~known
            if hit.any():
                out.append((np.flatnonzero(hit), pos[hit], pol))
                known |= hit
        return out, known

    def unknown(self, ids: np.ndarray) -> np.ndarray:
        """Mask of the episode ids (A,) without a plan."""
        return ~self._locate(np.asarray(ids, dtype=np.int64))[1]

    def needs_replan(self, table: np.ndarray) -> bool:
        """True if answering this states table re-plans some episode (slow: off-thread)."""
        ids, t = table[:, 0].astype(np.int64), int(table[0, 1]) if len(table) else 0
        return any(pol.needs_replan(idx, t) for _, idx, pol in self._locate(ids)[0])

    def command(self, table: np.ndarray) -> np.ndarray:
        """States table (A, 8) (STATE_FIELDS) -> command table (A', 8) (COMMAND_FIELDS)
        for the rows with a plan (rows without one are left out)."""
        ids = table[:, 0].astype(np.int64)
        parts = []
        for rows, idx, pol in self._locate(ids)[0]:
            t = int(table[rows[0], 1])
            u = pol.command(table[rows, 2:8], idx, t)
            parts.append(np.column_stack([table[rows, :2], u]))
        return np.concatenate(parts) if parts else np.zeros((0, len(COMMAND_FIELDS)))


class Recorder:
    """Collects one batch (episode ids 0..E-1 of a target set) into a Dataset."""

    def __init__(self, targets: TargetSet, seed: int, meta: dict, horizon: int = TASK.horizon):
        E, H = len(targets), int(horizon)
        self.targets, self.seed, self.meta = targets, int(seed), dict(meta)
        self.S = np.full((E, H, 6), np.nan)
        self.A = np.full((E, H, 6), np.nan)
        self.result = np.full((E, len(RESULT_FIELDS)), np.nan)
        self.steps_seen = 0
        self.event = threading.Event()
        """Set (by the caller) once every episode has its result."""

    @property
    def n_done(self) -> int:
        return int(np.isfinite(self.result[:, 0]).sum())

    @property
    def done(self) -> bool:
        return self.n_done == len(self.targets)

    def add_step(self, states: np.ndarray, commands: np.ndarray) -> None:
        """A states table (A, 8) and the command table (A, 8) sent for it."""
        e, t = states[:, 0].astype(np.int64), states[:, 1].astype(np.int64)
        ok = (e < len(self.targets)) & (t < self.S.shape[1])
        self.S[e[ok], t[ok]] = states[ok, 2:8]
        ce, ct = commands[:, 0].astype(np.int64), commands[:, 1].astype(np.int64)
        ok = (ce < len(self.targets)) & (ct < self.A.shape[1])
        self.A[ce[ok], ct[ok]] = commands[ok, 2:8]
        self.steps_seen += 1

    def add_result(self, table: np.ndarray) -> None:
        e = table[:, 0].astype(np.int64)
        ok = e < len(self.targets)
        self.result[e[ok]] = table[ok]

    def dataset(self, task: TaskParams = TASK) -> Dataset:
        if not self.done:
            raise ValueError(f"batch incomplete: {self.n_done}/{len(self.targets)} results")
        steps = self.result[:, 3].astype(np.int64)
        valid = np.arange(self.S.shape[1])[None, :] < steps[:, None]
        if not (np.all(np.isfinite(self.S[valid])) and np.all(np.isfinite(self.A[valid]))):
            raise ValueError("some steps of the batch were not recorded (lost messages?)")
        return Dataset.from_padded(self.S, self.A, steps, self.targets.q, self.targets.xy,
                                   self.result[:, 1], self.result[:, 2] > 0.5, self.result[:, 4],
                                   {**self.meta, 'target_set': self.targets.name,
                                    'seed': self.seed}, task)
