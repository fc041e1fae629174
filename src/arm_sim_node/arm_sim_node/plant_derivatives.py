"""Analytic derivatives of the arm plant (numba kernels + numpy wrappers), for the planner
and the policy gradient.

The dynamics are those of `arm_sim_node.plant.step` with `clamp=False` and no noise:
x' = f(x, u), x = (q1, q2, qdot1, qdot2) [rad, rad/s], u in [0, 1]^6. The kernels read the
plant constants from `ArmParams.as_vector()` (same layout as the simulator's kernel), so
planner and simulator can never disagree on the model. The joint bounds are not part of f
(they are a non-smooth clamp); the planner keeps its plans inside them with a penalty.
"""
from __future__ import annotations

import numba
import numpy as np

from .plant import DEFAULT, ArmParams

NX, NU = 4, 6


@numba.njit(cache=True, fastmath=True)
def f_step(x, u, p, xn, A, B, jac):
    """One deterministic Euler step of one arm: x (4,), u (6,), p = pvec -> xn (4,).

    With jac=True also writes A = df/dx (4, 4) and B = df/du (4, 6). u is not clipped:
    callers keep it in [0, 1]."""
    k1, k2, k3, kappa, dt = p[0], p[1], p[2], p[3], p[4]
    tau0 = 0.0
    tau1 = 0.0
    for m in range(6):
        z = kappa * u[m]
        uf = (max(z, 0.0) + np.log1p(np.exp(-abs(z)))) / kappa
        tau0 += p[15 + 2 * m] * uf
        tau1 += p[16 + 2 * m] * uf
    q1, q2, qd1, qd2 = x[0], x[1], x[2], x[3]
    s2 = np.sin(q2)
    c2 = np.cos(q2)
    r0 = tau0 + qd2 * (2.0 * qd1 + qd2) * k2 * s2 - (p[5] * qd1 + p[6] * qd2)
    r1 = tau1 - qd1 * qd1 * k2 * s2 - (p[7] * qd1 + p[8] * qd2)
    a = k1 + 2.0 * k2 * c2
    b = k3 + k2 * c2
    det = a * k3 - b * b
    mi00, mi01, mi11 = k3 / det, -b / det, a / det
    qdd0 = mi00 * r0 + mi01 * r1
    qdd1 = mi01 * r0 + mi11 * r1
    nqd1 = qd1 + dt * qdd0
    nqd2 = qd2 + dt * qdd1
    xn[0] = q1 + dt * nqd1
    xn[1] = q2 + dt * nqd2
    xn[2] = nqd1
    xn[3] = nqd2
    if not jac:
        return
    # d qdd / d q2 = M^-1 (d rhs/d q2 - dM/dq2 qdd)
    g0 = qd2 * (2.0 * qd1 + qd2) * k2 * c2 - (-2.0 * k2 * s2 * qdd0 - k2 * s2 * qdd1)
    g1 = -qd1 * qd1 * k2 * c2 - (-k2 * s2 * qdd0)
    aq0 = mi00 * g0 + mi01 * g1
    aq1 = mi01 * g0 + mi11 * g1
    # d rhs / d qdot
    e00 = 2.0 * qd2 * k2 * s2 - p[5]
    e01 = (2.0 * qd1 + 2.0 * qd2) * k2 * s2 - p[6]
    e10 = -2.0 * qd1 * k2 * s2 - p[7]
    e11 = -p[8]
    a00 = mi00 * e00 + mi01 * e10
    a01 = mi00 * e01 + mi01 * e11
    a10 = mi01 * e00 + mi11 * e10
    a11 = mi01 * e01 + mi11 * e11
    A[2, 0] = 0.0
    A[2, 1] = dt * aq0
    A[2, 2] = 1.0 + dt * a00
    A[2, 3] = dt * a01
    A[3, 0] = 0.0
    A[3, 1] = dt * aq1
    A[3, 2] = dt * a10
    A[3, 3] = 1.0 + dt * a11
    for j in range(4):
        A[0, j] = dt * A[2, j]
        A[1, j] = dt * A[3, j]
    A[0, 0] += 1.0
    A[1, 1] += 1.0
    for m in range(6):
        sg = 1.0 / (1.0 + np.exp(-kappa * u[m]))
        t0 = p[15 + 2 * m] * sg
        t1 = p[16 + 2 * m] * sg
        B[2, m] = dt * (mi00 * t0 + mi01 * t1)
        B[3, m] = dt * (mi01 * t0 + mi11 * t1)
        B[0, m] = dt * B[2, m]
        B[1, m] = dt * B[3, m]


@numba.njit(cache=True, fastmath=True)
def fk_jac(q1, q2, p, J):
    """End-effector (x, y) [m] of joint angles and its Jacobian J (2, 2) d(x, y)/d(q1, q2)."""
    l1, l2 = p[13], p[14]
    c1, s1 = np.cos(q1), np.sin(q1)
    c12, s12 = np.cos(q1 + q2), np.sin(q1 + q2)
    J[0, 0] = -l1 * s1 - l2 * s12
    J[0, 1] = -l2 * s12
    J[1, 0] = l1 * c1 + l2 * c12
    J[1, 1] = l2 * c12
    return l1 * c1 + l2 * c12, l1 * s1 + l2 * s12


@numba.njit(cache=True)
def _linearize_batch(x, u, p, xn, A, B):
    for b in range(x.shape[0]):
        f_step(x[b], u[b], p, xn[b], A[b], B[b], True)


def linearize(x: np.ndarray, u: np.ndarray, params: ArmParams = DEFAULT
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched step and Jacobians: x (B, 4), u (B, 6) -> x' (B, 4), A (B, 4, 4), B (B, 4, 6).

    x' equals plant.step(x, u, clamp=False) for u in [0, 1]."""
    x = np.ascontiguousarray(np.atleast_2d(x), dtype=float)
    u = np.ascontiguousarray(np.atleast_2d(u), dtype=float)
    n = len(x)
    xn, A, Bm = np.empty((n, NX)), np.empty((n, NX, NX)), np.empty((n, NX, NU))
    _linearize_batch(x, u, params.as_vector(), xn, A, Bm)
    return xn, A, Bm
