"""QOPS planner: the paper's cost, a per-target duration search, batched iLQR.

Movement duration is not given by the task: as in Rigoux et al. (2010) it emerges from the
trade-off between the discounted effort alpha ||u||^2 and the reward beta gamma^h for
reaching at step h. We solve a fixed-duration problem for every (target, duration) pair
of `PlannerSettings.durations` in one parallel batch (terminal cost on the end-effector
distance beyond `aim_radius`, plus velocity if `w_vel` > 0 (stop at the target); 0 means
passing through it, which the task allows: the episode ends within 1 cm), run each plan
with its feedback gains on the deterministic plant (joint bounds included), score it with
the paper's J, and keep per target the duration whose plan scores best.
A target that no duration reaches gets `reached=False` and a reason, never a silent plan.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numba
import numpy as np

from arm_sim_node.plant import DEFAULT, ArmParams, _step_one, start_state
from arm_sim_node.task import TASK, TaskParams

from .arm_ilqr import STATUS_TEXT, solve_batch


@dataclass(frozen=True)
class PlannerSettings:
    """Planner hyperparameters (defaults tuned on the 121 test targets)."""

    durations: tuple = (40, 50, 60, 70, 80, 90, 100, 115, 130, 150, 175, 200, 240, 300)
    """Candidate movement durations [steps of dt]; the best per target is kept."""
    replan_durations: tuple = (10, 20, 40, 70, 110, 160, 250)
    """Durations tried when a plan ends unreached during execution [steps]."""
    w_pos: float = 1e5
    """Terminal weight on (distance - aim_radius)^2 [1/m^2]."""
    aim_radius: float = 0.004
    """Terminal distance left free of cost [m] (< task reach radius 0.01)."""
    w_vel: float = 0.0
    """Terminal weight on |qdot|^2 [s^2/rad^2]; 0 = pass through the target."""
    w_lim: float = 1e3
    """Penalty weight on joints past their bounds [1/rad^2]."""
    max_iter: int = 100
    """iLQR iterations at most per problem."""
    tol: float = 1e-6
    """Convergence: relative cost decrease of an accepted step below tol."""
    mu_init: float = 1e-3
    """Initial Levenberg-Marquardt regularisation of Quu."""
    mu_max: float = 1e10
    """Give up when the regularisation exceeds this."""
    u_init: float = 0.05
    """Initial guess: constant activation of every muscle."""

    def __post_init__(self):
        durs = np.asarray(self.durations)
        if durs.ndim != 1 or len(durs) == 0 or np.any(durs < 1) or np.any(durs != np.floor(durs)):
            raise ValueError(f"durations must be positive integers, got {self.durations}")
        rd = np.asarray(self.replan_durations)
        if rd.ndim != 1 or len(rd) == 0 or np.any(rd < 1):
            raise ValueError(f"replan_durations must be positive integers, got {self.replan_durations}")
        for name in ('w_pos', 'w_lim', 'tol', 'mu_init', 'mu_max'):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        if not (0 <= self.aim_radius < TASK.reach_radius):
            raise ValueError(f"aim_radius must be in [0, {TASK.reach_radius}), got {self.aim_radius}")
        if not (np.isfinite(self.w_vel) and self.w_vel >= 0):
            raise ValueError(f"w_vel must be finite and >= 0, got {self.w_vel}")
        if not (1 <= int(self.max_iter) <= 10000):
            raise ValueError(f"max_iter must be in [1, 10000], got {self.max_iter}")
        if not (0 <= self.u_init <= 1):
            raise ValueError(f"u_init must be in [0, 1], got {self.u_init}")

    def as_dict(self) -> dict:
        d = asdict(self)
        d['durations'] = [int(v) for v in self.durations]
        d['replan_durations'] = [int(v) for v in self.replan_durations]
        return d

    def solver_config(self, task: TaskParams = TASK) -> np.ndarray:
        """The cfg vector of ilqr.solve_batch (layout ilqr.CFG_FIELDS)."""
        return np.array([task.alpha, task.gamma, self.w_pos, self.aim_radius, self.w_vel,
                         self.w_lim, self.max_iter, self.tol, self.mu_init, self.mu_max], float)


@dataclass
class Plans:
    """One plan per target (B targets, plan arrays padded to the longest duration Hp).

    Time-varying affine feedback law of plan b at step h < N[b]:
    u = clip(U[b, h] + K[b, h] (x - X[b, h]), 0, 1)."""

    targets_xy: np.ndarray
    """(B, 2) Cartesian targets [m]."""
    x0: np.ndarray
    """(B, 4) start states."""
    N: np.ndarray
    """(B,) chosen duration [steps]."""
    U: np.ndarray
    """(B, Hp, 6) feed-forward activations (zero after N)."""
    X: np.ndarray
    """(B, Hp+1, 4) reference states."""
    K: np.ndarray
    """(B, Hp, 6, 4) feedback gains."""
    J: np.ndarray
    """(B,) J of the plan on the deterministic plant (NaN where not reached)."""
    reach_step: np.ndarray
    """(B,) step at which the plan reaches (deterministic plant), -1 if never."""
    reached: np.ndarray
    """(B,) True where the chosen plan reaches the target."""
    reasons: list = field(default_factory=list)
    """Per target: '' or why no plan reaches it."""
    J_grid: np.ndarray | None = None
    """(B, D) J of every candidate duration (NaN: not reached)."""
    iterations: np.ndarray | None = None
    """(B, D) iLQR iterations per candidate."""
    status: np.ndarray | None = None
    """(B, D) ilqr status code per candidate."""

    def __len__(self) -> int:
        return len(self.N)

    def take(self, idx) -> 'Plans':
        """The plans of targets idx (index array or slice), per-candidate grids dropped."""
        idx = np.arange(len(self))[idx]
        return Plans(self.targets_xy[idx], self.x0[idx], self.N[idx], self.U[idx], self.X[idx],
                     self.K[idx], self.J[idx], self.reach_step[idx], self.reached[idx],
                     [self.reasons[i] for i in idx])


@numba.njit(cache=True, parallel=True, nogil=True)
def _evaluate(x0, tgt, U, X, K, N, p, alpha, beta, gamma, reach, J, hr, dmin):
    """Closed-loop run of each plan on the deterministic, clamped plant (simulator kernel)."""
    for q in numba.prange(x0.shape[0]):
        x = x0[q].copy()
        u = np.empty(6)
        xo = np.empty(4)
        Jq = 0.0
        g = 1.0
        hr[q] = -1
        dbest = 1e9
        for h in range(N[q]):
            for i in range(6):
                v = U[q, h, i]
                for j in range(4):
                    v += K[q, h, i, j] * (x[j] - X[q, h, j])
                u[i] = min(max(v, 0.0), 1.0)
            eff, d = _step_one(x, u, np.uint64(0), h, tgt[q], p, 0.0, xo)
            x[:] = xo
            Jq -= g * alpha * eff
            dbest = min(dbest, d)
            if d <= reach:
                Jq += g * beta
                hr[q] = h
                break
            g *= gamma
        J[q] = Jq
        dmin[q] = dbest


def _solve(tg: np.ndarray, x0: np.ndarray, N: np.ndarray, U: np.ndarray,
           settings: PlannerSettings, params: ArmParams, task: TaskParams) -> tuple:
    """iLQR on P problems (targets tg (P, 2), starts x0 (P, 4), durations N (P,)) from the
    initial controls U (P, Hp, 6) (overwritten by the plans), then each plan's closed-loop
    run on the deterministic plant: (U, X, K, J, reach step, closest distance, iLQR status,
    iLQR iterations), each (P, ...)."""
    P, Hp = U.shape[0], U.shape[1]
    X = np.zeros((P, Hp + 1, 4))
    K = np.zeros((P, Hp, 6, 4))
    cost, iters, status = np.zeros(P), np.zeros(P, np.int64), np.zeros(P, np.int64)
    p = params.as_vector()
    solve_batch(x0, tg, N, U, p, settings.solver_config(task), X, K, cost, iters, status)
    mask = np.arange(Hp)[None, :] >= N[:, None]
    U[mask] = 0.0
    K[mask] = 0.0
    J, hr, dmin = np.zeros(P), np.zeros(P, np.int64), np.zeros(P)
    _evaluate(x0, tg, U, X, K, N, p, task.alpha, task.beta, task.gamma,
              task.reach_radius, J, hr, dmin)
    return U, X, K, J, hr, dmin, status, iters


def _checked(targets_xy, x0, params: ArmParams) -> tuple[np.ndarray, np.ndarray]:
    """Targets (B, 2) and start states (B, 4) (None: the start posture) as finite arrays."""
    tg = np.ascontiguousarray(np.atleast_2d(targets_xy), dtype=float)
    B = len(tg)
    x0 = start_state(B, params) if x0 is None else np.ascontiguousarray(x0, dtype=float).reshape(B, 4)
    if not (np.all(np.isfinite(tg)) and np.all(np.isfinite(x0))):
        raise ValueError("targets and start states must be finite")
    return tg, x0


def plan(targets_xy: np.ndarray, x0: np.ndarray | None = None,
         settings: PlannerSettings = PlannerSettings(), durations=None,
         params: ArmParams = DEFAULT, task: TaskParams = TASK) -> Plans:
    """Plan for B targets (B, 2) [m] from start states x0 (B, 4) (default: the start
    posture), searching the duration over `durations` (default settings.durations)."""
    tg, x0 = _checked(targets_xy, x0, params)
    B = len(tg)
    durs = np.asarray(settings.durations if durations is None else durations, dtype=np.int64)
    D, Hp = len(durs), int(durs.max())
    tgP = np.repeat(tg, D, 0)
    x0P = np.repeat(x0, D, 0)
    NP = np.tile(durs, B)
    U0 = np.full((B * D, Hp, 6), float(settings.u_init))
    U, X, K, J, hr, dmin, status, iters = _solve(tgP, x0P, NP, U0, settings, params, task)
    Jg = np.where(hr >= 0, J, np.nan).reshape(B, D)
    ok = np.isfinite(Jg).any(1)
    best = np.where(ok, np.argmax(np.where(np.isfinite(Jg), Jg, -np.inf), 1),
                    np.argmin(dmin.reshape(B, D), 1))
    sel = np.arange(B) * D + best
    reasons = []
    for b in range(B):
        if ok[b]:
            reasons.append('')
        else:
            st = status.reshape(B, D)[b, best[b]]
            reasons.append(f"no duration in {durs.tolist()} reaches within {task.reach_radius} m: "
                           f"closest {dmin[sel[b]]:.4f} m at N={durs[best[b]]} "
                           f"(iLQR: {STATUS_TEXT[int(st)]})")
    return Plans(targets_xy=tg, x0=x0, N=durs[best], U=U[sel], X=X[sel], K=K[sel],
                 J=np.where(ok, J[sel], np.nan), reach_step=hr[sel], reached=ok,
                 reasons=reasons, J_grid=Jg, iterations=iters.reshape(B, D),
                 status=status.reshape(B, D))


def plan_warm(targets_xy: np.ndarray, x0: np.ndarray, N: np.ndarray, U0: np.ndarray,
              settings: PlannerSettings = PlannerSettings(), params: ArmParams = DEFAULT,
              task: TaskParams = TASK) -> Plans:
    """One plan per problem b of duration N[b] from x0[b] (B, 4) toward targets_xy[b] (B, 2),
    iLQR started from the controls U0[b, :N[b]] (B, >= max N, 6) instead of a constant:
    the local optimum near a given control sequence (e.g. the rest of a reference plan),
    where plan's cold start may land in another one of about the same J."""
    tg, x0 = _checked(targets_xy, x0, params)
    N = np.asarray(N, dtype=np.int64).reshape(-1)
    if len(N) != len(tg) or np.any(N < 1):
        raise ValueError(f"N must be {len(tg)} durations >= 1, got {N.tolist()}")
    Hp = int(N.max())
    U0 = np.asarray(U0, dtype=float)
    if U0.ndim != 3 or U0.shape[0] != len(tg) or U0.shape[1] < Hp or U0.shape[2] != 6 \
            or not np.all(np.isfinite(U0[:, :Hp])):
        raise ValueError(f"U0 must be finite ({len(tg)}, >= {Hp}, 6), got {U0.shape}")
    U = np.array(U0[:, :Hp], order='C')     # iLQR overwrites it
    U, X, K, J, hr, dmin, status, _ = _solve(tg, x0, N, U, settings, params, task)
    ok = hr >= 0
    reasons = ['' if ok[b] else f"the plan of {N[b]} steps does not reach within "
               f"{task.reach_radius} m: closest {dmin[b]:.4f} m (iLQR: {STATUS_TEXT[int(status[b])]})"
               for b in range(len(tg))]
    return Plans(targets_xy=tg, x0=x0, N=N, U=U, X=X, K=K, J=np.where(ok, J, np.nan),
                 reach_step=hr, reached=ok, reasons=reasons)


PLANS_SCHEMA, PLANS_VERSION = 'qops_plans', 1


def save_plans(path, plans: Plans, settings: PlannerSettings, meta: dict | None = None):
    """Write plans as .npz (schema 'qops_plans' v1, no pickle): targets_xy, x0, N, U, X, K,
    J, reach_step, reached, reasons (str array), metadata (JSON: settings + meta)."""
    from .npz_file import write_npz
    return write_npz(path, PLANS_SCHEMA, PLANS_VERSION, {'planner': settings.as_dict(), **(meta or {})},
                     targets_xy=plans.targets_xy, x0=plans.x0, N=plans.N, U=plans.U, X=plans.X,
                     K=plans.K, J=plans.J, reach_step=plans.reach_step, reached=plans.reached,
                     reasons=np.array(plans.reasons, dtype=str))


def load_plans(path) -> Plans:
    """Read a file of save_plans; ValueError if it is not one."""
    from .npz_file import read_npz
    d = read_npz(path, PLANS_SCHEMA, PLANS_VERSION, 'plans')
    return Plans(targets_xy=d['targets_xy'], x0=d['x0'], N=d['N'], U=d['U'], X=d['X'], K=d['K'],
                 J=d['J'], reach_step=d['reach_step'], reached=d['reached'],
                 reasons=[str(r) for r in d['reasons']])
