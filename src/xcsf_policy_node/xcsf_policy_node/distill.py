"""Distillation of per-target weight steps into one population (ROS-free; the gradient
optimiser's `distill` rule, issue 20).

Each trial j has its own step delta_j = scale_j dir_j of the prediction weights (sparse over
classifiers) and the states it visits under it. The prediction is linear in the weights
with the match sets and fitness weights held (they depend on the state only):
u(s) = Phi(s) theta, Phi(s) = [a_i (x0, z(s))]_{i in M(s)}. The shared step is

    Delta = argmin  sum_r w_r |Phi_r (Delta - delta_j(r))|^2 + lam |Delta|^2

over every row r (state, its trial j(r)): the one change of the population that reproduces,
at the states each target visits, the outputs of that target's own step (a trial whose
scale is 0 asks to keep its outputs: the local criterion). The row weights w_r (1 unless
given) let some trials' wishes count more, e.g. those of the targets already reached. Solved by conjugate gradients on
the normal equations, preconditioned by each classifier's (n+1) x (n+1) diagonal block; the
m outputs are independent problems solved together.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from .match_sets import match_sets
from .policy import normalise_states
from .xcsf import XCSF

LAMBDA = 1e-3
"""Ridge weight of |Delta|^2 (a classifier matched nowhere keeps its weights)."""
CG_ITERATIONS = 30


@njit(cache=True)
def _row(moff, mcls, ma, Xt, W, r, out):
    """out[r] (m,) = Phi_r W for weights W (size, n1, m)."""
    n1, m = Xt.shape[1], out.shape[1]
    for o in range(m):
        out[r, o] = 0.0
    for k in range(moff[r], moff[r + 1]):
        i, a = mcls[k], ma[k]
        for j in range(n1):
            c = a * Xt[r, j]
            for o in range(m):
                out[r, o] += c * W[i, j, o]


@njit(parallel=True, cache=True)
def _apply(moff, mcls, ma, Xt, W, out):
    """out (R, m) = Phi_r W for weights W (size, n1, m)."""
    for r in prange(len(Xt)):
        _row(moff, mcls, ma, Xt, W, r, out)


@njit(parallel=True, cache=True)
def _adjoint(coff, crow, ca, Xt, Y, out):
    """out (size, n1, m) = sum_r Phi_r^T Y_r, per classifier over its rows (CSC)."""
    n1, m = Xt.shape[1], Y.shape[1]
    for i in prange(len(coff) - 1):
        for j in range(n1):
            for o in range(m):
                out[i, j, o] = 0.0
        for k in range(coff[i], coff[i + 1]):
            r, a = crow[k], ca[k]
            for j in range(n1):
                c = a * Xt[r, j]
                for o in range(m):
                    out[i, j, o] += c * Y[r, o]


@njit(parallel=True, cache=True)
def _blocks(coff, crow, ca, Xt, lam, out):
    """out (size, n1, n1) = sum_r a^2 x x^T + lam I per classifier."""
    n1 = Xt.shape[1]
    for i in prange(len(coff) - 1):
        for j in range(n1):
            for l in range(n1):
                out[i, j, l] = lam if j == l else 0.0
        for k in range(coff[i], coff[i + 1]):
            r, c = crow[k], ca[k] * ca[k]
            for j in range(n1):
                for l in range(n1):
                    out[i, j, l] += c * Xt[r, j] * Xt[r, l]


@njit(cache=True)
def _targets(moff, mcls, ma, Xt, order, roff, doff, dcls, dval, scale, scratch, out):
    """out (R, m): row r's target Phi_r delta_j(r), delta_j = scale_j dir_j; rows grouped by
    trial (order, roff); scratch (size, n1, m) zeros, left zero."""
    for t in range(len(roff) - 1):
        for q in range(doff[t], doff[t + 1]):
            scratch[dcls[q]] = dval[q] * scale[t]
        for p in range(roff[t], roff[t + 1]):
            _row(moff, mcls, ma, Xt, scratch, order[p], out)
        for q in range(doff[t], doff[t + 1]):
            scratch[dcls[q]] = 0.0


def distill(model: XCSF, states: np.ndarray, trial: np.ndarray, dirs: tuple, scale: np.ndarray,
            lam: float = LAMBDA, iterations: int = CG_ITERATIONS,
            weight: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Shared step Delta (D,) (module docstring) and info {rows, residual, misfit}.

    states (R, 6) policy rows (q*, x_t) the trials visit; trial (R,) their trial indices;
    dirs (off (M+1,), classifiers (K,), blocks (K, n+1, m) or (K, (n+1) m)) the per-trial
    directions; scale (M,) each trial's step length along its direction (0: keep its
    outputs); weight (R,) > 0 the rows' weights w_r (None: all 1). residual: |r| / |b| of
    the normal equations at the end; misfit: |Phi Delta - y| / |y| over the rows (weighted)."""
    size, n1, m = model.pop.size, model.n_in + 1, model.n_out
    states = np.ascontiguousarray(states, dtype=np.float64)
    trial = np.asarray(trial, np.int64)
    off, cls, val = (np.asarray(dirs[0], np.int64), np.asarray(dirs[1], np.int64),
                     np.ascontiguousarray(np.asarray(dirs[2], np.float64).reshape(-1, n1, m)))
    scale = np.asarray(scale, np.float64)
    M = len(off) - 1
    if states.ndim != 2 or states.shape[1] != 6 or len(trial) != len(states):
        raise ValueError("states must be (R, 6) with one trial index per row")
    if len(scale) != M or (len(trial) and (trial.min() < 0 or trial.max() >= M)):
        raise ValueError(f"need a scale per trial ({M}) and trial indices below it")
    if weight is not None:
        weight = np.asarray(weight, np.float64)
        if weight.shape != trial.shape or not np.all(np.isfinite(weight) & (weight > 0)):
            raise ValueError("weight must hold one finite weight > 0 per row")
    Z = normalise_states(states)
    active = None if model.support is None else model.support.inside(Z)
    moff, mcls, ma = match_sets(model, Z, active)
    Xt = np.column_stack([np.full(len(Z), float(model.config.prediction_offset)), Z])
    row_of = np.repeat(np.arange(len(Z)), np.diff(moff))
    if weight is not None:          # Phi_r scaled by sqrt(w_r): so are its targets and fits
        ma = ma * np.sqrt(weight)[row_of]
    csc = np.argsort(mcls, kind='stable')
    coff = np.r_[0, np.cumsum(np.bincount(mcls, minlength=size))].astype(np.int64)
    crow, ca = row_of[csc].astype(np.int64), ma[csc]
    order = np.argsort(trial, kind='stable').astype(np.int64)
    roff = np.r_[0, np.cumsum(np.bincount(trial, minlength=M))].astype(np.int64)
    Y = np.zeros((len(Z), m))
    _targets(moff, mcls, ma, Xt, order, roff, off, cls, val, scale, np.zeros((size, n1, m)), Y)
    b = np.zeros((size, n1, m))
    _adjoint(coff, crow, ca, Xt, Y, b)
    P = np.zeros((size, n1, n1))
    _blocks(coff, crow, ca, Xt, float(lam), P)
    Pinv = np.linalg.inv(P)
    y = np.zeros((len(Z), m))

    def normal(x):
        _apply(moff, mcls, ma, Xt, x, y)
        out = np.empty_like(x)
        _adjoint(coff, crow, ca, Xt, y, out)
        return out + lam * x

    x = np.zeros_like(b)
    b2 = float(np.sum(b * b))
    r = b.copy()
    if b2 > 0:
        z = Pinv @ r
        p, rz = z.copy(), float(np.sum(r * z))
        for _ in range(int(iterations)):
            Ap = normal(p)
            alpha = rz / float(np.sum(p * Ap))
            x += alpha * p
            r -= alpha * Ap
            z = Pinv @ r
            rz, rz_old = float(np.sum(r * z)), rz
            if rz == 0.0:                   # solved exactly
                break
            p = z + (rz / rz_old) * p
    _apply(moff, mcls, ma, Xt, x, y)
    y2 = float(np.sum(Y * Y))
    return x.ravel(), {'rows': int(len(Z)),
                       'residual': float(np.sqrt(np.sum(r * r) / b2)) if b2 > 0 else 0.0,
                       'misfit': float(np.sqrt(np.sum((y - Y) ** 2) / y2)) if y2 > 0 else 0.0}
