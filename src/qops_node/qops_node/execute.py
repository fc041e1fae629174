"""Run plans on the noisy plant: time-varying feedback, re-planning where a plan ends unreached.

`FeedbackPolicy` is a `run_episodes` policy (one call per step of the batch): episode b at
step t applies u = clip(U_b[t] + K_b[t] (x - X_b[t]), 0, 1). An episode still running when
its plan ends is re-planned from its measured state (batched over all such episodes, short
durations `PlannerSettings.replan_durations`), so noise never leaves it stranded.
"""
from __future__ import annotations

import numpy as np

from arm_sim_node.episodes import EpisodeResults, run_episodes
from arm_sim_node.plant import DEFAULT, ArmParams, forward_kinematics
from arm_sim_node.task import TASK, TaskParams

from .planner import Plans, PlannerSettings, plan


def feedback_command(U: np.ndarray, K: np.ndarray, X: np.ndarray, x: np.ndarray) -> np.ndarray:
    """u = clip(U + K (x - X), 0, 1): U (A, 6), K (A, 6, 4), X (A, 4), x (A, 4) -> (A, 6)."""
    return np.clip(U + np.einsum('aij,aj->ai', K, x - X), 0.0, 1.0)


class FeedbackPolicy:
    """Executes one plan per episode (episode i of the batch <- plans[i]) with re-planning.

    Call it once per step with the states of the active episodes (A, 6) = (q*, q, qdot) and
    their batch indices (A,), as `run_episodes` does; it returns activations (A, 6)."""

    def __init__(self, plans: Plans, horizon: int = TASK.horizon,
                 settings: PlannerSettings = PlannerSettings(), replan: bool = True,
                 params: ArmParams = DEFAULT, task: TaskParams = TASK):
        B, H = len(plans), int(horizon)
        self.settings, self.replan, self.params, self.task = settings, replan, params, task
        self.targets_xy = plans.targets_xy
        self.U = np.zeros((B, H, 6))
        self.X = np.zeros((B, H + 1, 4))
        self.K = np.zeros((B, H, 6, 4))
        self.end = np.zeros(B, dtype=np.int64)
        self.replans = np.zeros(B, dtype=np.int64)
        """Number of re-plans per episode."""
        self._write(np.arange(B), 0, plans)
        self.t = 0

    def _write(self, rows: np.ndarray, t: int, plans: Plans) -> None:
        H = self.U.shape[1]
        n = np.minimum(plans.N, H - t)
        for j, b in enumerate(rows):  # one slice copy per (re)planned episode
            self.U[b, t:t + n[j]] = plans.U[j, :n[j]]
            self.K[b, t:t + n[j]] = plans.K[j, :n[j]]
            self.X[b, t:t + n[j] + 1] = plans.X[j, :n[j] + 1]
        self.end[rows] = t + n

    def __call__(self, states: np.ndarray, idx: np.ndarray) -> np.ndarray:
        t = self.t
        self.t += 1
        return self.command(states, idx, t)

    def needs_replan(self, idx: np.ndarray, t: int) -> bool:
        """True if some episode of idx (A,) is past the end of its plan at step t."""
        return bool(np.any(self.end[idx] <= t))

    def command(self, states: np.ndarray, idx: np.ndarray, t: int) -> np.ndarray:
        """Activations (A, 6) of episodes idx (A,) in states (A, 6) at step t (re-plans
        the episodes whose plan has ended; beyond the horizon the last command is held)."""
        x = states[:, 2:]
        t = min(int(t), self.U.shape[1] - 1)
        late = self.end[idx] <= t
        if late.any():
            if self.replan:
                rows = idx[late]
                p = plan(self.targets_xy[rows], x[late], self.settings,
                         durations=self.settings.replan_durations, params=self.params,
                         task=self.task)
                self._write(rows, t, p)
                self.replans[rows] += 1
            else:  # hold the last command and gains around the final reference state
                rows = idx[late]
                e = self.end[rows]
                last = np.maximum(e - 1, 0)
                self.U[rows, t:] = self.U[rows, last][:, None]
                self.K[rows, t:] = self.K[rows, last][:, None]
                self.X[rows, t:] = self.X[rows, e][:, None]
                self.end[rows] = self.U.shape[1]
        return feedback_command(self.U[idx, t], self.K[idx, t], self.X[idx, t], x)


def execute(plans: Plans, q_targets: np.ndarray, *, seed: int = 0, keys: np.ndarray | None = None,
            noise_std: float = 0.02, horizon: int | None = None,
            settings: PlannerSettings = PlannerSettings(), replan: bool = True,
            record: bool = False, params: ArmParams = DEFAULT,
            task: TaskParams = TASK) -> tuple[EpisodeResults, FeedbackPolicy]:
    """Run plans[i] toward q_targets[i] (B, 2) on the noisy plant (episode noise keys from
    seed or keys). Returns the episode results and the policy (re-plan counts)."""
    q_targets = np.asarray(q_targets, dtype=float).reshape(-1, 2)
    if not np.allclose(forward_kinematics(q_targets, params), plans.targets_xy, atol=1e-9):
        raise ValueError("plans were made for other targets than q_targets")
    H = int(task.horizon if horizon is None else horizon)
    pol = FeedbackPolicy(plans, H, settings, replan, params, task)
    res = run_episodes(pol, q_targets, seed=seed, keys=keys, noise_std=noise_std, horizon=H,
                       params=params, task=task, record=record)
    return res, pol
