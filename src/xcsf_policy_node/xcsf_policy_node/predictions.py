"""Linear predictions of the m outputs, updated by recursive least squares (JavaXCSF's
PredictionLinearRLS, multi-output): y_hat = W^T x~ with x~ = (x0, x) (n+1,), x0 the
prediction offset (bias input); W (n+1, m); one gain matrix P (n+1, n+1) per classifier,
shared by the m outputs (they see the same inputs). Initial W = 0, P = rls_init_scale x I.

RLS step (forgetting factor lambda): k = P x~ / (lambda + x~^T P x~);
W += k (y - W^T x~)^T; P = (P - k x~^T P) / lambda.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def extend(x, x0, out):
    """out (n+1,) = (x0, x)."""
    out[0] = x0
    for k in range(x.size):
        out[k + 1] = x[k]


@njit(cache=True)
def predict(W, xt, out):
    """out (m,) = W^T xt for W (n+1, m), xt (n+1,)."""
    n1, m = W.shape
    for o in range(m):
        acc = 0.0
        for j in range(n1):
            acc += W[j, o] * xt[j]
        out[o] = acc


@njit(cache=True)
def reset_gain(P, scale):
    n1 = P.shape[0]
    for i in range(n1):
        for j in range(n1):
            P[i, j] = scale if i == j else 0.0


@njit(cache=True)
def rls_update(W, P, xt, y, lam, tmp_p, tmp_yhat):
    """One RLS step in place for W (n+1, m), P (n+1, n+1); tmp_p (n+1,), tmp_yhat (m,)
    are scratch. P stays symmetric (updated from the symmetric formula)."""
    n1, m = W.shape
    den = lam
    for i in range(n1):
        acc = 0.0
        for j in range(n1):
            acc += P[i, j] * xt[j]
        tmp_p[i] = acc                     # P x~
        den += xt[i] * acc
    predict(W, xt, tmp_yhat)
    for i in range(n1):
        g = tmp_p[i] / den                 # gain k
        for o in range(m):
            W[i, o] += g * (y[o] - tmp_yhat[o])
    inv_lam = 1.0 / lam
    for i in range(n1):
        for j in range(n1):
            P[i, j] = (P[i, j] - tmp_p[i] * tmp_p[j] / den) * inv_lam


def batch_least_squares(X: np.ndarray, Y: np.ndarray, x0: float = 1.0,
                        rls_init_scale: float = 1000.0) -> np.ndarray:
    """Reference: the ridge solution RLS converges to from P0 = s I, W0 = 0 (lambda = 1):
    W = (X~^T X~ + I / s)^-1 X~^T Y, X (B, n), Y (B, m) -> W (n+1, m)."""
    Xt = np.concatenate([np.full((len(X), 1), x0), X], 1)
    A = Xt.T @ Xt + np.eye(Xt.shape[1]) / rls_init_scale
    return np.linalg.solve(A, Xt.T @ Y)
