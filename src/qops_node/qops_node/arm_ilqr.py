"""Batched iLQR on the arm's reaching problems (numba, one problem per prange iteration).

`solve_batch` runs a whole iLQR for each of P problems in parallel (targets x durations),
each with its own duration N_p:

    cost = sum_{h<N} gamma^h (alpha ||u_h||^2 + c_lim(x_h))
         + gamma^N (w_pos max(|fk(q_N) - target| - aim_radius, 0)^2 + w_vel |qdot_N|^2 + c_lim(x_N))

c_lim(x) = w_lim sum_j (joint j past its bound)^2 keeps plans inside the joint box (the
plant clamps there; f itself is the unclamped plant, dynamics.f_step). Forward passes clip
u to [0, 1] and use a backtracking line search on the actual/expected cost reduction;
Levenberg-Marquardt regularisation x10 on failure, /4 on success.
"""
from __future__ import annotations

import numba
import numpy as np

from arm_sim_node.plant_derivatives import f_step, fk_jac
from .ilqr import backward_pass

CONVERGED, MAX_ITER, REG_FAILED = 0, 1, 2
STATUS_TEXT = {CONVERGED: 'converged', MAX_ITER: 'iteration limit',
               REG_FAILED: 'regularisation limit (no descent direction)'}

# layout of the solver configuration vector `cfg`
CFG_FIELDS = ('alpha', 'gamma', 'w_pos', 'aim_radius', 'w_vel', 'w_lim', 'max_iter',
              'tol', 'mu_init', 'mu_max')


@numba.njit(cache=True, fastmath=True)
def _limit_cost(x, p, w, g, lx, lxx, deriv):
    """Quadratic penalty on joints past their bounds, scaled by g; optional derivatives."""
    c = 0.0
    for j in range(2):
        v = 0.0
        if x[j] > p[11 + j]:
            v = x[j] - p[11 + j]
        elif x[j] < p[9 + j]:
            v = x[j] - p[9 + j]
        if v != 0.0:
            c += w * v * v
            if deriv:
                lx[j] += 2.0 * g * w * v
                lxx[j, j] += 2.0 * g * w
    return g * c


@numba.njit(cache=True, fastmath=True)
def _terminal_cost(x, target, p, c, g, lx, lxx, deriv):
    w_pos, r, w_vel, w_lim = c[2], c[3], c[4], c[5]
    J = np.empty((2, 2))
    ex, ey = fk_jac(x[0], x[1], p, J)
    ex -= target[0]
    ey -= target[1]
    d = np.sqrt(ex * ex + ey * ey)
    cost = g * w_vel * (x[2] * x[2] + x[3] * x[3])
    if deriv:
        for i in range(4):
            lx[i] = 0.0
            for j in range(4):
                lxx[i, j] = 0.0
        lx[2] += 2.0 * g * w_vel * x[2]
        lx[3] += 2.0 * g * w_vel * x[3]
        lxx[2, 2] += 2.0 * g * w_vel
        lxx[3, 3] += 2.0 * g * w_vel
    if d > r and d > 1e-12:
        hng = d - r
        cost += g * w_pos * hng * hng
        if deriv:
            # d/de (d - r)^2 = 2 (d - r) e / d ; Hessian in e: 2 ee^T/d^2 + 2 (d-r)/d (I - ee^T/d^2)
            ux, uy = ex / d, ey / d
            f = hng / d
            gx, gy = 2.0 * g * w_pos * f * ex, 2.0 * g * w_pos * f * ey
            h00 = 2.0 * g * w_pos * (ux * ux + f * (1.0 - ux * ux))
            h01 = 2.0 * g * w_pos * (ux * uy - f * ux * uy)
            h11 = 2.0 * g * w_pos * (uy * uy + f * (1.0 - uy * uy))
            for i in range(2):
                lx[i] += J[0, i] * gx + J[1, i] * gy
                for j in range(2):
                    lxx[i, j] += (J[0, i] * (h00 * J[0, j] + h01 * J[1, j])
                                  + J[1, i] * (h01 * J[0, j] + h11 * J[1, j]))
    cost += _limit_cost(x, p, w_lim, g, lx, lxx, deriv)
    return cost


@numba.njit(cache=True, fastmath=True)
def _rollout(x0, U, Uref, Xref, k, K, a, N, p, c, Xn, Un, target, use_fb):
    """Forward pass: u_h = clip(Uref_h + a k_h + K_h (x_h - Xref_h)); returns the cost."""
    alpha, gamma, w_lim = c[0], c[1], c[5]
    dummy_x = np.empty(4)
    dummy_xx = np.empty((4, 4))
    A = np.empty((4, 4))
    B = np.empty((4, 6))
    for i in range(4):
        Xn[0, i] = x0[i]
    cost = 0.0
    g = 1.0
    for h in range(N):
        e = 0.0
        for i in range(6):
            v = U[h, i]
            if use_fb:
                v = Uref[h, i] + a * k[h, i]
                for j in range(4):
                    v += K[h, i, j] * (Xn[h, j] - Xref[h, j])
            v = min(max(v, 0.0), 1.0)
            Un[h, i] = v
            e += v * v
        cost += g * alpha * e
        if h > 0:
            cost += _limit_cost(Xn[h], p, w_lim, g, dummy_x, dummy_xx, False)
        f_step(Xn[h], Un[h], p, Xn[h + 1], A, B, False)
        g *= gamma
    cost += _terminal_cost(Xn[N], target, p, c, g, dummy_x, dummy_xx, False)
    return cost


@numba.njit(cache=True, fastmath=True)
def _solve_one(x0, target, N, U, p, c, X, K):
    """iLQR on one problem; U (>=N, 6) initial controls (overwritten by the plan),
    X (>=N+1, 4) and K (>=N, 6, 4) outputs. Returns (cost, iterations, status)."""
    alpha, gamma, w_lim = c[0], c[1], c[5]
    max_iter, tol, mu, mu_max = int(c[6]), c[7], c[8], c[9]
    fx = np.zeros((N, 4, 4))
    fu = np.zeros((N, 4, 6))
    lx = np.zeros((N + 1, 4))
    lxx = np.zeros((N + 1, 4, 4))
    lu = np.zeros((N, 6))
    luu = np.zeros((N, 6, 6))
    lux = np.zeros((N, 6, 4))
    k = np.zeros((N, 6))
    Xn = np.empty((N + 1, 4))
    Un = np.empty((N, 6))
    xs = np.empty(4)
    lo = np.zeros(6)
    hi = np.ones(6)
    cost = _rollout(x0, U, U, X, k, K, 0.0, N, p, c, X, Un, target, False)
    for h in range(N):
        for i in range(6):
            U[h, i] = Un[h, i]
    status = MAX_ITER
    it = 0
    while it < max_iter:
        it += 1
        g = 1.0
        for h in range(N):
            f_step(X[h], U[h], p, xs, fx[h], fu[h], True)
            for i in range(6):
                lu[h, i] = 2.0 * g * alpha * U[h, i]
                luu[h, i, i] = 2.0 * g * alpha
            for i in range(4):
                lx[h, i] = 0.0
                for j in range(4):
                    lxx[h, i, j] = 0.0
            if h > 0:
                _limit_cost(X[h], p, w_lim, g, lx[h], lxx[h], True)
            g *= gamma
        _terminal_cost(X[N], target, p, c, g, lx[N], lxx[N], True)
        ok, dV1, dV2 = backward_pass(N, fx, fu, lx, lxx, lu, luu, lux, U, lo, hi, mu, k, K)
        while not ok:
            mu = max(mu * 10.0, 1e-6)
            if mu > mu_max:
                break
            ok, dV1, dV2 = backward_pass(N, fx, fu, lx, lxx, lu, luu, lux, U, lo, hi, mu, k, K)
        if not ok:
            status = REG_FAILED
            break
        kmax = 0.0
        for h in range(N):
            for i in range(6):
                kmax = max(kmax, abs(k[h, i]))
        if kmax < 1e-6:
            status = CONVERGED
            break
        accepted = False
        a = 1.0
        new_cost = cost
        for _ in range(12):
            new_cost = _rollout(x0, U, U, X, k, K, a, N, p, c, Xn, Un, target, True)
            expected = -(a * dV1 + a * a * dV2)
            if expected > 0.0 and (cost - new_cost) / expected > 0.05:
                accepted = True
                break
            if expected <= 0.0 and new_cost < cost:
                accepted = True
                break
            a *= 0.5
        if accepted:
            rel = (cost - new_cost) / max(abs(cost), 1e-9)
            cost = new_cost
            for h in range(N):
                for i in range(6):
                    U[h, i] = Un[h, i]
                for i in range(4):
                    X[h + 1, i] = Xn[h + 1, i]
            mu = mu / 4.0 if mu > 1e-8 else 0.0
            if rel < tol:
                status = CONVERGED
                break
        else:
            mu = max(mu * 10.0, 1e-6)
            if mu > mu_max:
                status = REG_FAILED
                break
    # feedback gains of the final plan (a last Riccati sweep around it)
    g = 1.0
    for h in range(N):
        f_step(X[h], U[h], p, xs, fx[h], fu[h], True)
        for i in range(6):
            lu[h, i] = 2.0 * g * alpha * U[h, i]
        for i in range(4):
            lx[h, i] = 0.0
            for j in range(4):
                lxx[h, i, j] = 0.0
        if h > 0:
            _limit_cost(X[h], p, w_lim, g, lx[h], lxx[h], True)
        g *= gamma
    _terminal_cost(X[N], target, p, c, g, lx[N], lxx[N], True)
    mu_f = 1e-9
    ok = False
    while not ok and mu_f < 1e12:
        ok, dV1, dV2 = backward_pass(N, fx, fu, lx, lxx, lu, luu, lux, U, lo, hi, mu_f, k, K)
        mu_f *= 100.0
    if not ok:
        K[:N] = 0.0
    return cost, it, status


@numba.njit(cache=True, parallel=True, nogil=True)
def solve_batch(x0, targets, N, U, p, c, X, K, cost, iters, status):
    """Solve P problems in parallel. x0 (P, 4) start states, targets (P, 2) [m],
    N (P,) durations [steps], U (P, Hmax, 6) initial controls -> plans (in place),
    X (P, Hmax+1, 4), K (P, Hmax, 6, 4), cost/iters/status (P,) outputs."""
    for q in numba.prange(x0.shape[0]):
        cst, it, st = _solve_one(x0[q], targets[q], N[q], U[q], p, c, X[q], K[q])
        cost[q] = cst
        iters[q] = it
        status[q] = st
