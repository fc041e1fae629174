"""QOPS labels of visited states (DAgger): the action QOPS would take in a state.

A policy state s = (q*, q, qdot) (DESIGN.md 4.12) holds its own target q*. Its label is the
first action of a QOPS plan from the arm state (q, qdot) toward fk(q*), duration searched
over `durations` (default PlannerSettings.replan_durations, the durations a running QOPS
episode re-plans with): u = clip(U_0, 0, 1) (the plan starts at s, so its feedback term is
zero). Batched: B states are one planner call. A state is refused, with its reason, when
it is not 6 finite numbers, when q* or q is outside the joint box, or when no duration's
plan reaches the target from there (`reached` False); refused rows get NaN actions.

`feedback_labels` is the other labelling the study compares: the feedback law
u = clip(U_t + K_t (x - X_t), 0, 1) of the plan from the start posture, at the state's step t.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from arm_sim_node.batch_protocol import STATE_FIELDS
from arm_sim_node.plant import DEFAULT, ArmParams, forward_kinematics
from arm_sim_node.task import TASK, TaskParams

from .execute import feedback_command
from .npz_file import read_npz, write_npz
from .planner import Plans, PlannerSettings, plan


REQUEST_FIELDS = STATE_FIELDS
"""Rows of ~/label/request: (episode, t, q*1, q*2, q1, q2, qdot1, qdot2); episode and t are
the caller's ids, echoed in the result."""
RESULT_FIELDS = ('episode', 't', 'ok', 'u1', 'u2', 'u3', 'u4', 'u5', 'u6')
"""Rows of ~/label/result: ok 1 (labelled) or 0 (refused: u NaN, reason on ~/label/status)."""
TRAJECTORY_FIELDS = ('episode', 'k', 'q_target1', 'q_target2', 'q1', 'q2', 'qdot1', 'qdot2',
                     'u1', 'u2', 'u3', 'u4', 'u5', 'u6')
"""Rows of ~/label/trajectories: step k of the plan from the state of request row `episode`
(its state and action: trajectory_labels)."""


@dataclass
class Labels:
    """Labels of B states: actions (B, 6) in [0, 1] (NaN where refused), ok (B,) and per
    state '' or the reason it was refused; plans: the planner calls made (one per state
    planned)."""

    actions: np.ndarray
    ok: np.ndarray
    reasons: list = field(default_factory=list)
    plans: int = 0
    plan_set: Plans | None = None
    """The plans of the ok rows, in row order (trajectory_labels)."""

    def as_dict(self) -> dict:
        return {'actions': self.actions.tolist(), 'ok': self.ok.tolist(),
                'reasons': list(self.reasons), 'plans': int(self.plans)}


def check_states(states, params: ArmParams = DEFAULT) -> tuple[np.ndarray, list[str]]:
    """States as a (B, 6) float array and per row '' or why it cannot be labelled (NaN,
    q* or q outside the joint box); ValueError if the array is not (B, 6)."""
    S = np.asarray(states, dtype=np.float64)
    if S.ndim == 1 and S.size % 6 == 0 and S.size:
        S = S.reshape(-1, 6)
    if S.ndim != 2 or S.shape[1] != 6 or len(S) == 0:
        raise ValueError(f"states must be a non-empty (B, 6) array (q*1, q*2, q1, q2, "
                         f"qdot1, qdot2), got shape {S.shape}")
    lo, hi = np.asarray(params.q_min), np.asarray(params.q_max)
    reasons = []
    for s in S:   # per-row messages (B strings), not numerics
        if not np.all(np.isfinite(s)):
            reasons.append('state has NaN or infinite values')
        elif np.any(s[0:2] < lo) or np.any(s[0:2] > hi):
            reasons.append(f'target q* {np.round(s[0:2], 4).tolist()} outside the joint box '
                           f'{list(params.q_min)}..{list(params.q_max)}')
        elif np.any(s[2:4] < lo - 1e-9) or np.any(s[2:4] > hi + 1e-9):
            reasons.append(f'joint angles q {np.round(s[2:4], 4).tolist()} outside the joint '
                           f'box {list(params.q_min)}..{list(params.q_max)}')
        else:
            reasons.append('')
    return S, reasons


def plan_labels(states, settings: PlannerSettings = PlannerSettings(), durations=None,
                params: ArmParams = DEFAULT, task: TaskParams = TASK) -> Labels:
    """Label states (B, 6) by the first action of a plan from each (module docstring)."""
    S, reasons = check_states(states, params)
    B = len(S)
    good = np.array([r == '' for r in reasons])
    A = np.full((B, 6), np.nan)
    ok = np.zeros(B, dtype=bool)
    p = None
    if good.any():
        rows = np.flatnonzero(good)
        durs = settings.replan_durations if durations is None else durations
        p = plan(forward_kinematics(S[rows, 0:2], params), S[rows, 2:6], settings,
                 durations=durs, params=params, task=task)
        A[rows] = np.clip(p.U[:, 0], 0.0, 1.0)
        ok[rows] = p.reached
        for j, b in enumerate(rows):
            if not p.reached[j]:
                reasons[b] = f'unreachable target from this state: {p.reasons[j]}'
                A[b] = np.nan
        p = p.take(np.flatnonzero(p.reached))
    return Labels(A, ok, reasons, int(good.sum()), p)


def trajectory_index(p: Plans, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """(plan b, step h) of every stride-th step of each plan until it reaches (or its end)."""
    n = np.where(p.reach_step >= 0, p.reach_step + 1, p.N)
    k = np.arange(p.U.shape[1])
    return np.nonzero((k[None, :] < n[:, None]) & (k[None, :] % int(stride) == 0))


def trajectory_labels(lab: Labels, states: np.ndarray, stride: int = 1
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Every `stride`-th step of each ok row's plan until it reaches (deterministic plant) as
    labelled pairs: policy states (m, 6) = (q* of the row, X_k) and actions clip(U_k)
    (m, 6). A plan from a visited state is a small demonstration from there."""
    p = lab.plan_set
    if p is None or len(p) == 0:
        return np.zeros((0, 6)), np.zeros((0, 6))
    S = np.asarray(states, dtype=np.float64).reshape(-1, 6)[lab.ok]
    b, h = trajectory_index(p, stride)
    return (np.column_stack([S[b, 0:2], p.X[b, h]]), np.clip(p.U[b, h], 0.0, 1.0))


def feedback_labels(states: np.ndarray, t: np.ndarray, plans: Plans,
                    rows: np.ndarray) -> np.ndarray:
    """Feedback-law labels (A, 6) of states (A, 6) at steps t (A,) of plans[rows] (A,)
    (after a plan's last step: its last gains around its final state)."""
    N = plans.N[rows]
    h = np.minimum(t, N - 1)
    ref = np.where((t < N)[:, None], plans.X[rows, h], plans.X[rows, N])
    return feedback_command(plans.U[rows, h], plans.K[rows, h], ref, states[:, 2:6])


def request_table(dims: list[tuple[str, int, int]], data) -> np.ndarray:
    """The (B, 8) table of a ~/label/request message (layout as batch_protocol's tables);
    ValueError if the layout is not [B, 8] or an id is not a non-negative integer. State
    values are not checked here: a bad row is refused on its own (check_states)."""
    k = len(REQUEST_FIELDS)
    buf = np.asarray(data, dtype=np.float64).ravel()
    if len(dims) == 2:
        rows, cols = int(dims[0][1]), int(dims[1][1])
    elif len(dims) == 0 and buf.size % k == 0:
        rows, cols = buf.size // k, k
    else:
        raise ValueError(f"expected a [rows, {k}] layout {REQUEST_FIELDS}, got {len(dims)} dims")
    if cols != k:
        raise ValueError(f"expected {k} fields {REQUEST_FIELDS}, got {cols}")
    if buf.size != rows * cols or rows == 0:
        raise ValueError(f"layout says {rows}x{cols} values, data has {buf.size} (need >= 1 row)")
    t = buf.reshape(rows, cols)
    ids = t[:, :2]
    if not np.all(np.isfinite(ids)) or np.any(ids < 0) or np.any(ids != np.floor(ids)):
        raise ValueError("episode and t must be non-negative integers")
    return t


def answer(table: np.ndarray, settings: PlannerSettings = PlannerSettings(),
           durations=None, params: ArmParams = DEFAULT, task: TaskParams = TASK,
           stride: int = 0) -> tuple[np.ndarray, np.ndarray, dict]:
    """Label the rows of a request table (B, 8): the result table (B, 9) (RESULT_FIELDS),
    with stride > 0 the trajectory table (m, 14) (TRAJECTORY_FIELDS: every stride-th step
    of each plan, trajectory_labels; else (0, 14)) and the status (JSON-able: rows,
    labelled, refused [{episode, t, reason}], plans, trajectory_rows, label_s, first /
    last episode id)."""
    t0 = time.perf_counter()
    lab = plan_labels(table[:, 2:8], settings, durations, params, task)
    res = np.column_stack([table[:, :2], lab.ok.astype(float), lab.actions])
    traj = np.zeros((0, len(TRAJECTORY_FIELDS)))
    if stride > 0 and lab.plan_set is not None:
        b, h = trajectory_index(lab.plan_set, stride)
        S, A = trajectory_labels(lab, table[:, 2:8], stride)
        traj = np.column_stack([table[lab.ok, 0][b], h, S, A])
    refused = [{'episode': int(table[i, 0]), 't': int(table[i, 1]), 'reason': lab.reasons[i]}
               for i in np.flatnonzero(~lab.ok)]
    return res, traj, {'rows': len(table), 'labelled': int(lab.ok.sum()), 'refused': refused,
                 'plans': lab.plans, 'trajectory_rows': len(traj),
                 'label_s': round(time.perf_counter() - t0, 3),
                 'first': int(table[0, 0]), 'last': int(table[-1, 0])}


def subsample(recorded: dict[int, np.ndarray], ids: np.ndarray, n: int,
              rng: np.random.Generator) -> np.ndarray:
    """n state rows (STATE_FIELDS: episode, t, state) of recorded episodes {id: rows (T, 8)}:
    spread evenly over the episodes ids (the first n mod E get one more), uniform over
    each episode's steps (an episode shorter than its share gives all its rows)."""
    E = len(ids)
    per = np.full(E, n // E) + (np.arange(E) < n % E)
    rows = []
    for e, k in zip(ids, per):
        r = recorded.get(int(e))
        if r is None or not k:
            continue
        rows.append(r[np.sort(rng.choice(len(r), size=min(int(k), len(r)), replace=False))])
    return np.concatenate(rows) if rows else np.zeros((0, len(STATE_FIELDS)))


LABELS_SCHEMA, LABELS_VERSION = 'qops_labels', 1


def save_labels(path, states: np.ndarray, actions: np.ndarray, meta: dict | None = None):
    """Write labelled states as .npz (schema 'qops_labels' v1, no pickle): states (n, 6)
    policy states, actions (n, 6) in [0, 1], metadata (JSON). Atomic (temporary + rename)."""
    S, A = np.asarray(states, np.float64), np.asarray(actions, np.float64)
    if S.ndim != 2 or S.shape[1] != 6 or A.shape != S.shape:
        raise ValueError(f"labels need states and actions (n, 6), got {S.shape}, {A.shape}")
    if not (np.all(np.isfinite(S)) and np.all(np.isfinite(A))) or np.any((A < 0) | (A > 1)):
        raise ValueError("labels must be finite with actions in [0, 1]")
    return write_npz(path, LABELS_SCHEMA, LABELS_VERSION, meta or {}, states=S, actions=A)


def load_labels(path) -> tuple[np.ndarray, np.ndarray]:
    """(states (n, 6), actions (n, 6)) of a save_labels file; ValueError if it is not one."""
    d = read_npz(path, LABELS_SCHEMA, LABELS_VERSION, 'labels')
    S, A = d.get('states'), d.get('actions')
    if S is None or A is None or S.ndim != 2 or S.shape[1] != 6 or A.shape != S.shape \
            or not (np.all(np.isfinite(S)) and np.all(np.isfinite(A))):
        raise ValueError(f"{path}: states and actions must be finite (n, 6) arrays")
    return S, A
