"""The two-joint, six-muscle arm of Marin et al. (2011), Appendix A (DESIGN.md section 4).

Pure, batch-first numpy functions (a planner can linearise them) plus one fused numba
kernel for the simulator's hot loop. Plant state x = (q1, q2, qdot1, qdot2) [rad, rad/s],
activations u in [0, 1]^6 in the muscle order of Appendix A:
shoulder flexor, shoulder extensor, elbow flexor, elbow extensor, bi-articular flexor,
bi-articular extensor.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numba
import numpy as np

from .fastmath import exp_neg, log1p_unit, sincos
from .noise import normal_pair_from_counter


def _tup(*rows):
    return tuple(tuple(float(v) for v in r) for r in rows)


@dataclass(frozen=True)
class ArmParams:
    """Constants of Appendix A, as printed (DESIGN.md section 4, items 1-5)."""

    m1: float = 1.4
    """Mass of segment 1 [kg] (not used by the printed dynamics)."""
    m2: float = 1.1
    """Mass of segment 2 [kg]."""
    l1: float = 0.30
    """Length of segment 1 [m]."""
    l2: float = 0.35
    """Length of segment 2 [m]."""
    s1: float = 0.11
    s2: float = 0.16
    """Printed 'inertia' column; enters k2 = m2 l1 s2 as the formulas say."""
    d1: float = 0.025
    d2: float = 0.045
    """Printed 'centre of mass distance' column; enters k1 and k3."""
    kappa: float = 25.0
    """Softplus ('Heaviside filter') sharpness."""
    moment_arms: tuple = field(default=_tup(
        [0.04, 0.0], [-0.04, 0.0], [0.0, 0.025], [0.0, -0.025], [0.028, 0.028], [-0.035, -0.035]))
    """A, shape (6, 2) [m]; the printed -0.35 is the typo -0.035."""
    tension: tuple = (700.0, 382.0, 572.0, 445.0, 159.0, 318.0)
    """T, maximal muscle tension [N]."""
    damping: tuple = field(default=_tup([0.05, 0.025], [0.025, 0.05]))
    """B, viscous joint damping [N.m.s/rad]."""
    dt: float = 0.002
    """Euler step [s]."""
    q_min: tuple = (-0.6, -0.2)
    q_max: tuple = (2.6, 3.0)
    """Joint bounds [rad]; a joint past a bound is clamped and its velocity zeroed."""
    q_start: tuple = (0.5, 0.59)
    """Start posture [rad] (velocity zero)."""

    @property
    def k1(self) -> float:
        return self.d1 + self.d2 + self.m2 * self.l1 ** 2

    @property
    def k2(self) -> float:
        return self.m2 * self.l1 * self.s2

    @property
    def k3(self) -> float:
        return self.d2

    @property
    def A(self) -> np.ndarray:
        """Moment arms, (6, 2)."""
        return np.array(self.moment_arms)

    @property
    def AT(self) -> np.ndarray:
        """Torque per unit filtered activation, (6, 2): A scaled by the tensions T."""
        return np.array(self.moment_arms) * np.array(self.tension)[:, None]

    def as_vector(self) -> np.ndarray:
        """Flat float64 vector for the numba kernel (layout of _unpack)."""
        return np.concatenate([
            [self.k1, self.k2, self.k3, self.kappa, self.dt],
            np.array(self.damping).ravel(), self.q_min, self.q_max, [self.l1, self.l2],
            self.AT.ravel()])


DEFAULT = ArmParams()


def start_state(batch: int, params: ArmParams = DEFAULT) -> np.ndarray:
    """Start states x0, (batch, 4)."""
    x = np.zeros((batch, 4))
    x[:, :2] = params.q_start
    return x


def filter_activation(u: np.ndarray, eps: np.ndarray | float = 0.0,
                      params: ArmParams = DEFAULT) -> np.ndarray:
    """u~ = softplus(kappa u (1 + eps)) / kappa, any shape; u clipped to [0, 1]."""
    z = params.kappa * np.clip(u, 0.0, 1.0) * (1.0 + eps)
    return np.logaddexp(0.0, z) / params.kappa


def mass_matrix(q2: np.ndarray, params: ArmParams = DEFAULT) -> np.ndarray:
    """M(q2), (..., 2, 2) [kg m^2]."""
    c2 = np.cos(q2)
    m12 = params.k3 + params.k2 * c2
    return np.stack([np.stack([params.k1 + 2 * params.k2 * c2, m12], -1),
                     np.stack([m12, np.full_like(c2, params.k3)], -1)], -2)


def joint_torque(u_filtered: np.ndarray, params: ArmParams = DEFAULT) -> np.ndarray:
    """tau = A^T (T * u~), (..., 6) -> (..., 2) [N m]."""
    return u_filtered @ params.AT


def acceleration(x: np.ndarray, tau: np.ndarray, params: ArmParams = DEFAULT) -> np.ndarray:
    """qddot = M^-1 (tau - C - B qdot), (B, 4), (B, 2) -> (B, 2) [rad/s^2]."""
    q2, qd1, qd2 = x[:, 1], x[:, 2], x[:, 3]
    s2 = np.sin(q2)
    k1, k2, k3 = params.k1, params.k2, params.k3
    D = np.array(params.damping)
    rhs = tau - np.stack([-qd2 * (2 * qd1 + qd2) * k2 * s2, qd1 ** 2 * k2 * s2], -1) \
        - x[:, 2:] @ D.T
    c2 = np.cos(q2)
    a, b, d = k1 + 2 * k2 * c2, k3 + k2 * c2, k3
    det = a * d - b * b
    return np.stack([(d * rhs[:, 0] - b * rhs[:, 1]) / det,
                     (a * rhs[:, 1] - b * rhs[:, 0]) / det], -1)


def step(x: np.ndarray, u: np.ndarray, eps: np.ndarray | float = 0.0,
         params: ArmParams = DEFAULT, clamp: bool = True) -> np.ndarray:
    """One semi-implicit Euler step: (B, 4), (B, 6), eps (B, 6) or 0 -> (B, 4).

    Pure and differentiable almost everywhere (clamp=False removes the joint bounds,
    e.g. for linearisation)."""
    tau = joint_torque(filter_activation(u, eps, params), params)
    qd = x[:, 2:] + params.dt * acceleration(x, tau, params)
    q = x[:, :2] + params.dt * qd
    if clamp:
        lo, hi = np.asarray(params.q_min), np.asarray(params.q_max)
        out = (q < lo) | (q > hi)
        q = np.clip(q, lo, hi)
        qd = np.where(out, 0.0, qd)
    return np.concatenate([q, qd], -1)


def forward_kinematics(q: np.ndarray, params: ArmParams = DEFAULT) -> np.ndarray:
    """End-effector position [m], (..., 2) joint angles -> (..., 2)."""
    q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
    return np.stack([params.l1 * np.cos(q1) + params.l2 * np.cos(q12),
                     params.l1 * np.sin(q1) + params.l2 * np.sin(q12)], -1)


def inverse_kinematics(xy: np.ndarray, params: ArmParams = DEFAULT) -> tuple[np.ndarray, np.ndarray]:
    """Elbow-positive (q2 >= 0) joint angles for Cartesian points, (..., 2) -> (..., 2).

    Returns (q, reachable): reachable is False where the point is out of the annulus or
    the solution leaves the joint box."""
    xy = np.asarray(xy, dtype=float)
    l1, l2 = params.l1, params.l2
    r2 = np.sum(xy ** 2, -1)
    c2 = (r2 - l1 ** 2 - l2 ** 2) / (2 * l1 * l2)
    ok = np.abs(c2) <= 1.0
    q2 = np.arccos(np.clip(c2, -1.0, 1.0))
    q1 = np.arctan2(xy[..., 1], xy[..., 0]) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
    q1 = (q1 - params.q_min[0]) % (2 * np.pi) + params.q_min[0]  # first turn above q1_min
    q = np.stack([q1, q2], -1)
    ok &= np.all((q >= np.asarray(params.q_min)) & (q <= np.asarray(params.q_max)), -1)
    return q, ok


# ---------------------------------------------------------------- fused simulator kernel
# Straight-line arithmetic and selects only (fastmath.py replaces libm), so LLVM
# vectorises the loop over the batch.

@numba.njit(cache=True, fastmath=True, error_model='numpy', inline='always')
def _muscle(u, e, kappa, noise_std):
    """(u clipped, filtered noisy activation u~) of one muscle."""
    um = min(max(u, 0.0), 1.0)
    z = kappa * um * (1.0 + noise_std * e)
    a = min(abs(z), 50.0)   # log(1 + e^-50) < 2e-22: below rounding of max(z, 0)
    return um, (max(z, 0.0) + log1p_unit(exp_neg(a))) / kappa


# Called (not inlined) twins for the scalar path: one compile each instead of a dozen
# inlined copies (numba's inliner is slow). Not cached themselves (same qualname as the
# inline originals); their callers' caches hold the linked code.
_muscle_call = numba.njit(fastmath=True, error_model='numpy')(_muscle.py_func)
_normal_pair_call = numba.njit(error_model='numpy')(normal_pair_from_counter.py_func)


@numba.njit(cache=True, fastmath=True, error_model='numpy')
def _step_values(q1, q2, qd1, qd2, u0, u1, u2, u3, u4, u5, key, t, tx, ty, p, noise_std):
    """One noisy step of one episode on scalars (the batch kernel's arithmetic, for
    single-episode callers); returns (q1, q2, qd1, qd2, effort, dist)."""
    kappa = p[3]
    e0, e1 = _normal_pair_call(key, t, 0)
    e2, e3 = _normal_pair_call(key, t, 1)
    e4, e5 = _normal_pair_call(key, t, 2)
    v0, f0 = _muscle_call(u0, e0, kappa, noise_std)
    v1, f1 = _muscle_call(u1, e1, kappa, noise_std)
    v2, f2 = _muscle_call(u2, e2, kappa, noise_std)
    v3, f3 = _muscle_call(u3, e3, kappa, noise_std)
    v4, f4 = _muscle_call(u4, e4, kappa, noise_std)
    v5, f5 = _muscle_call(u5, e5, kappa, noise_std)
    effort = v0 * v0 + v1 * v1 + v2 * v2 + v3 * v3 + v4 * v4 + v5 * v5
    tau0 = p[15] * f0 + p[17] * f1 + p[19] * f2 + p[21] * f3 + p[23] * f4 + p[25] * f5
    tau1 = p[16] * f0 + p[18] * f1 + p[20] * f2 + p[22] * f3 + p[24] * f4 + p[26] * f5
    q1, q2, qd1, qd2, d = _dynamics_call(q1, q2, qd1, qd2, tau0, tau1, tx, ty, p)
    return q1, q2, qd1, qd2, effort, d


@numba.njit(cache=True, fastmath=True, error_model='numpy', inline='always')
def _step_one(x, u, key, t, target, p, noise_std, out_x):
    """Advance one episode by one step (x (4,), u (6,), target (2,) arrays; out_x may be x);
    returns (effort ||clip(u)||^2, end-effector distance to the target after the step)."""
    q1, q2, qd1, qd2, eff, dist = _step_values(x[0], x[1], x[2], x[3], u[0], u[1], u[2], u[3],
                                               u[4], u[5], key, t, target[0], target[1], p,
                                               noise_std)
    out_x[0], out_x[1], out_x[2], out_x[3] = q1, q2, qd1, qd2
    return eff, dist


_CHUNK = 256
"""Episodes per vectorised block."""


@numba.njit(cache=True, fastmath=True, error_model='numpy', inline='always')
def _dynamics(q1, q2, qd1, qd2, tau0, tau1, tx, ty, p):
    """Semi-implicit Euler step, joint bounds, end-effector distance; scalars."""
    k1, k2, k3, dt = p[0], p[1], p[2], p[4]
    s2, c2 = sincos(q2)
    r0 = tau0 + qd2 * (2.0 * qd1 + qd2) * k2 * s2 - (p[5] * qd1 + p[6] * qd2)
    r1 = tau1 - qd1 * qd1 * k2 * s2 - (p[7] * qd1 + p[8] * qd2)
    a = k1 + 2.0 * k2 * c2
    b = k3 + k2 * c2
    inv = 1.0 / (a * k3 - b * b)
    qd1 = qd1 + dt * (k3 * r0 - b * r1) * inv
    qd2 = qd2 + dt * (a * r1 - b * r0) * inv
    q1 = q1 + dt * qd1
    q2 = q2 + dt * qd2
    lo1, lo2, hi1, hi2 = p[9], p[10], p[11], p[12]
    out1 = (q1 < lo1) | (q1 > hi1)
    out2 = (q2 < lo2) | (q2 > hi2)
    q1 = min(max(q1, lo1), hi1)
    q2 = min(max(q2, lo2), hi2)
    qd1 = 0.0 if out1 else qd1
    qd2 = 0.0 if out2 else qd2
    s1, c1 = sincos(q1)
    s2, c2 = sincos(q2)
    ex = p[13] * c1 + p[14] * (c1 * c2 - s1 * s2) - tx
    ey = p[13] * s1 + p[14] * (s1 * c2 + c1 * s2) - ty
    return q1, q2, qd1, qd2, np.sqrt(ex * ex + ey * ey)


_dynamics_call = numba.njit(fastmath=True, error_model='numpy')(_dynamics.py_func)


@numba.njit(cache=True, fastmath=True, error_model='numpy', inline='always')
def _block(x, u, keys, t, targets, p, noise_std, effort, dist, b0, m, buf, kb, tb):
    """Step episodes b0 .. b0+m-1 (m <= _CHUNK) in passes over local structure-of-arrays
    rows (buf: 0-3 state, 4-9 u, 10-11 target, 12-17 eps, 18-23 u~): every pass is one
    simple loop over the block that touches only buf/kb/tb at fixed row offsets, so
    LLVM proves it free of aliasing and vectorises it, and each helper is inlined once
    (numba's inliner is slow: one call site per helper keeps compilation short)."""
    for i in range(m):
        b = b0 + i
        buf[0, i], buf[1, i], buf[2, i], buf[3, i] = x[b, 0], x[b, 1], x[b, 2], x[b, 3]
        buf[4, i], buf[5, i], buf[6, i] = u[b, 0], u[b, 1], u[b, 2]
        buf[7, i], buf[8, i], buf[9, i] = u[b, 3], u[b, 4], u[b, 5]
        buf[10, i], buf[11, i] = targets[b, 0], targets[b, 1]
        kb[i], tb[i] = keys[b], t[b]
    for j in range(3):
        for i in range(m):
            buf[12 + 2 * j, i], buf[13 + 2 * j, i] = normal_pair_from_counter(kb[i], tb[i], j)
    kappa = p[3]
    for r in range(6):
        for i in range(m):
            buf[4 + r, i], buf[18 + r, i] = _muscle(buf[4 + r, i], buf[12 + r, i], kappa, noise_std)
    for i in range(m):
        tau0 = (p[15] * buf[18, i] + p[17] * buf[19, i] + p[19] * buf[20, i]
                + p[21] * buf[21, i] + p[23] * buf[22, i] + p[25] * buf[23, i])
        tau1 = (p[16] * buf[18, i] + p[18] * buf[19, i] + p[20] * buf[20, i]
                + p[22] * buf[21, i] + p[24] * buf[22, i] + p[26] * buf[23, i])
        buf[12, i] = (buf[4, i] * buf[4, i] + buf[5, i] * buf[5, i] + buf[6, i] * buf[6, i]
                      + buf[7, i] * buf[7, i] + buf[8, i] * buf[8, i] + buf[9, i] * buf[9, i])
        buf[0, i], buf[1, i], buf[2, i], buf[3, i], buf[13, i] = _dynamics(
            buf[0, i], buf[1, i], buf[2, i], buf[3, i], tau0, tau1, buf[10, i], buf[11, i], p)
    for i in range(m):
        b = b0 + i
        x[b, 0], x[b, 1], x[b, 2], x[b, 3] = buf[0, i], buf[1, i], buf[2, i], buf[3, i]
        effort[b], dist[b] = buf[12, i], buf[13, i]


@numba.njit(cache=True, fastmath=True, error_model='numpy', nogil=True)
def _batch_step_serial(x, u, keys, t, targets, p, noise_std, effort, dist):
    """p: the parameter vector as a tuple (an array argument would add refcount calls)."""
    n = x.shape[0]
    buf = np.empty((24, _CHUNK))
    kb = np.empty(_CHUNK, dtype=np.uint64)
    tb = np.empty(_CHUNK, dtype=np.int64)
    for b0 in range(0, n, _CHUNK):
        _block(x, u, keys, t, targets, p, noise_std, effort, dist, b0, min(_CHUNK, n - b0),
               buf, kb, tb)


PARALLEL_MIN_BATCH = 2048
"""Batches at least this large are split across threads (the kernel releases the GIL)."""
_POOL: list = []


def _pool():
    if not _POOL:
        from concurrent.futures import ThreadPoolExecutor
        n = max(1, min(numba.config.NUMBA_NUM_THREADS, os.cpu_count() or 1))
        _POOL.append((n, ThreadPoolExecutor(n, thread_name_prefix='arm_plant') if n > 1 else None))
    return _POOL[0]


def batch_step_inplace(x: np.ndarray, u: np.ndarray, keys: np.ndarray, t: np.ndarray,
                       targets_xy: np.ndarray, pvec: np.ndarray, noise_std: float,
                       effort: np.ndarray, dist: np.ndarray) -> None:
    """Fused noisy step of B episodes, in place.

    x (B, 4) float64 C-contiguous, updated; u (B, 6); keys (B,) uint64 episode noise
    keys; t (B,) int64 step index of each episode; targets_xy (B, 2) [m];
    pvec = ArmParams.as_vector(); effort (B,) gets ||clip(u)||^2, dist (B,) the
    end-effector distance to the target after the step [m]. The kernel is vectorised
    (SIMD over episodes); batches of PARALLEL_MIN_BATCH or more run on all cores."""
    p = tuple(pvec.tolist())
    n = x.shape[0]
    threads, pool = _pool() if n >= PARALLEL_MIN_BATCH else (1, None)
    if pool is None:
        _batch_step_serial(x, u, keys, t, targets_xy, p, noise_std, effort, dist)
        return
    cuts = np.linspace(0, n, threads + 1).astype(int)
    futs = [pool.submit(_batch_step_serial, x[a:b], u[a:b], keys[a:b], t[a:b], targets_xy[a:b],
                        p, noise_std, effort[a:b], dist[a:b]) for a, b in zip(cuts[:-1], cuts[1:])]
    for f in futs:
        f.result()
