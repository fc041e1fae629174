"""Baseline for the QOPS planning time: a plain-numpy iLQR (one target, one duration).

The textbook way to write it: finite-difference derivatives of `arm_sim_node.plant.step`
(one numpy call for all time steps and perturbations), Python loops over time in the
backward pass and in the line-search rollouts, the activation box enforced by clipping
(and zeroing the gains of clipped muscles). Same cost as the planner: discounted effort
alpha gamma^t ||u||^2 and a terminal cost w_pos (max(d - aim_radius, 0))^2 + w_vel |qdot|^2
on the end-effector distance d; the joint-limit penalty is left out. Not used by the
system: `bench/qops.py` times it beside the batched numba planner.
"""
from __future__ import annotations

import numpy as np

from arm_sim_node import plant
from arm_sim_node.task import TASK

H_FD = 1e-6


def _terminal(x: np.ndarray, target: np.ndarray, s) -> float:
    d = np.linalg.norm(plant.forward_kinematics(x[None, :2])[0] - target)
    return s.w_pos * max(d - s.aim_radius, 0.0) ** 2 + s.w_vel * float(x[2:] @ x[2:])


def _terminal_derivs(x: np.ndarray, target: np.ndarray, s) -> tuple[np.ndarray, np.ndarray]:
    """Gradient (4,) and Hessian (4, 4) of the terminal cost by central differences."""
    e = np.eye(4) * 1e-4
    g = np.array([(_terminal(x + e[i], target, s) - _terminal(x - e[i], target, s)) / 2e-4
                  for i in range(4)])
    Hm = np.empty((4, 4))
    for i in range(4):
        for j in range(4):
            Hm[i, j] = (_terminal(x + e[i] + e[j], target, s)
                        - _terminal(x + e[i] - e[j], target, s)
                        - _terminal(x - e[i] + e[j], target, s)
                        + _terminal(x - e[i] - e[j], target, s)) / 4e-8
    return g, 0.5 * (Hm + Hm.T)


def _rollout(x0, U):
    X = np.empty((len(U) + 1, 4))
    X[0] = x0
    for t in range(len(U)):
        X[t + 1] = plant.step(X[t][None], U[t][None])[0]
    return X


def _cost(X, U, target, s, disc):
    return float(TASK.alpha * np.sum(disc * np.sum(U * U, 1))) + _terminal(X[-1], target, s)


def _linearize(X, U):
    """A (N, 4, 4), B (N, 4, 6) by forward differences, one plant.step call."""
    N = len(U)
    x = np.repeat(X[:-1], 11, 0)
    u = np.repeat(U, 11, 0)
    k = np.arange(N) * 11
    for i in range(4):
        x[k + 1 + i, i] += H_FD
    for i in range(6):
        u[k + 5 + i, i] += H_FD
    f = plant.step(x, u).reshape(N, 11, 4)
    d = (f[:, 1:] - f[:, :1]) / H_FD          # (N, 10, 4): rows = perturbed inputs
    return np.transpose(d[:, :4], (0, 2, 1)), np.transpose(d[:, 4:], (0, 2, 1))


def solve(xy_target: np.ndarray, N: int, settings, x0: np.ndarray | None = None,
          max_iter: int = 100) -> dict:
    """iLQR for one target [m] and N steps; returns cost, iterations, final distance [m]."""
    s, target = settings, np.asarray(xy_target, float)
    x0 = plant.start_state(1)[0] if x0 is None else np.asarray(x0, float)
    disc = TASK.gamma ** np.arange(N)
    U = np.full((N, 6), s.u_init)
    X = _rollout(x0, U)
    J = _cost(X, U, target, s, disc)
    mu, it = s.mu_init, 0
    for it in range(1, max_iter + 1):
        A, B = _linearize(X, U)
        Vx, Vxx = _terminal_derivs(X[-1], target, s)
        k, K = np.zeros((N, 6)), np.zeros((N, 6, 4))
        ok = True
        for t in range(N - 1, -1, -1):
            a, b = A[t], B[t]
            lu, luu = 2 * TASK.alpha * disc[t] * U[t], 2 * TASK.alpha * disc[t] * np.eye(6)
            Qx, Qu = a.T @ Vx, lu + b.T @ Vx
            Qxx, Qux = a.T @ Vxx @ a, b.T @ Vxx @ a
            Quu = luu + b.T @ Vxx @ b + mu * np.eye(6)
            try:
                L = np.linalg.cholesky(Quu)
            except np.linalg.LinAlgError:
                ok = False
                break
            kt = -np.linalg.solve(L.T, np.linalg.solve(L, Qu))
            Kt = -np.linalg.solve(L.T, np.linalg.solve(L, Qux))
            free = ((U[t] + kt) > 0.0) & ((U[t] + kt) < 1.0)   # clipped muscles: no feedback
            kt = np.clip(U[t] + kt, 0.0, 1.0) - U[t]             # and a step to the bound
            Kt[~free] = 0.0
            k[t], K[t] = kt, Kt
            Vx = Qx + Kt.T @ Quu @ kt + Kt.T @ Qu + Qux.T @ kt
            Vxx = Qxx + Kt.T @ Quu @ Kt + Kt.T @ Qux + Qux.T @ Kt
            Vxx = 0.5 * (Vxx + Vxx.T)
        if not ok:
            mu *= 10.0
            if mu > s.mu_max:
                break
            continue
        accepted = False
        for step in (1.0, 0.5, 0.25, 0.1, 0.05):
            Xn, Un = np.empty_like(X), np.empty_like(U)
            Xn[0] = x0
            for t in range(N):
                Un[t] = np.clip(U[t] + step * k[t] + K[t] @ (Xn[t] - X[t]), 0.0, 1.0)
                Xn[t + 1] = plant.step(Xn[t][None], Un[t][None])[0]
            Jn = _cost(Xn, Un, target, s, disc)
            if Jn < J:
                accepted = True
                break
        if not accepted:
            mu *= 10.0
            if mu > s.mu_max:
                break
            continue
        done = (J - Jn) / max(abs(J), 1e-12) < s.tol
        X, U, J, mu = Xn, Un, Jn, max(mu / 10.0, 1e-6)
        if done:
            break
    d = float(np.linalg.norm(plant.forward_kinematics(X[-1:, :2])[0] - target))
    return {'cost': J, 'iterations': it, 'final_distance': d}
