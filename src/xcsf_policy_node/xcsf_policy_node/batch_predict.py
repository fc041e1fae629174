"""Batched, parallel Eq. (2) prediction kernels with candidate pruning.

A state is matched only against the candidates of its group: groups are states sharing
their first g inputs (for the arm policy: the target q*, constant during an episode), and a
group's candidates are the classifiers whose bounding box contains the group's g leading
inputs (`candidates`). Each candidate then gets the full box test and the exact distance.
Prediction weights come from a (K, D) table (D = size x (n+1) x m, classifier-major, row
0 of each classifier the bias): state b uses row variant[b]; K = 1 is the population itself.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange



@njit(parallel=True, cache=True)
def candidates(G, center, hw, size):
    """Candidate lists of the groups G (E, g): CSR (offsets (E+1,), indices)."""
    E, g = G.shape
    counts = np.zeros(E + 1, np.int64)
    for e in prange(E):
        c = 0
        for i in range(size):
            ok = True
            for k in range(g):
                if abs(G[e, k] - center[i, k]) > hw[i, k]:
                    ok = False
                    break
            if ok:
                c += 1
        counts[e + 1] = c
    off = np.cumsum(counts)
    idx = np.empty(off[-1], np.int64)
    for e in prange(E):
        p = off[e]
        for i in range(size):
            ok = True
            for k in range(g):
                if abs(G[e, k] - center[i, k]) > hw[i, k]:
                    ok = False
                    break
            if ok:
                idx[p] = i
                p += 1
    return off, idx


@njit(inline='always')
def add_prediction(out, b, X, Wtab, k, c, f, x0):
    """out[b] += f (x~^T W) with W classifier c's (n+1, m) block of weight row Wtab[k]
    (classifier-major, bias row first) and x~ = (x0, X[b])."""
    n, m = X.shape[1], out.shape[1]
    base = c * (n + 1) * m
    for o in range(m):
        v = x0 * Wtab[k, base + o]
        for j in range(n):
            v += Wtab[k, base + (j + 1) * m + o] * X[b, j]
        out[b, o] += f * v


@njit(inline='always')
def matches(X, b, i, center, inv, hw):
    """Whether classifier i matches state X[b]: inside its bounding box, then d^2 < 1."""
    n = X.shape[1]
    for j in range(n):
        if abs(X[b, j] - center[i, j]) > hw[i, j]:
            return False
    d2 = 0.0
    for r in range(n):
        acc = 0.0
        for j in range(n):
            acc += inv[i, r, j] * (X[b, j] - center[i, j])
        d2 += acc * acc
    return d2 < 1.0


@njit(cache=True)
def _one(X, b, k, off, idx, g, center, inv, hw, fit, Wtab, x0, out):
    """Eq. (2) for state b with weights Wtab[k]; returns coverage."""
    n = X.shape[1]
    m = out.shape[1]
    for o in range(m):
        out[b, o] = 0.0
    fsum = 0.0
    for p in range(off[g], off[g + 1]):
        i = idx[p]
        if not matches(X, b, i, center, inv, hw):
            continue
        f = fit[i]
        fsum += f
        add_prediction(out, b, X, Wtab, k, i, f, x0)
    if fsum > 0.0:
        for o in range(m):
            out[b, o] /= fsum
        return True
    return False


@njit(parallel=True, cache=True)
def predict_parallel(X, group, variant, off, idx, center, inv, hw, fit, Wtab, x0, out, covered):
    """out (B, m), covered (B,) for states X (B, n); zeros where nothing matches."""
    for b in prange(X.shape[0]):
        covered[b] = _one(X, b, variant[b], off, idx, group[b], center, inv, hw, fit, Wtab,
                          x0, out)


@njit(cache=True, nogil=True)
def predict_serial(X, group, variant, off, idx, center, inv, hw, fit, Wtab, x0, out, covered):
    """Same as predict_parallel, one thread (small batches: no thread start-up)."""
    for b in range(X.shape[0]):
        covered[b] = _one(X, b, variant[b], off, idx, group[b], center, inv, hw, fit, Wtab,
                          x0, out)


@njit(cache=True)
def _cell_range(c, h, lo, w, cells):
    a = int(np.floor((c - h - lo) / w))
    b = int(np.floor((c + h - lo) / w))
    return min(max(a, 0), cells - 1), min(max(b, 0), cells - 1)


@njit(cache=True)
def grid_index(center, hw, size, g, cells, lo, hi):
    """Uniform grid over the first g (1 or 2) inputs, cells^g cells over [lo, hi]: CSR lists
    (offsets (cells^g + 1,), indices) of the classifiers whose box overlaps each cell."""
    w = (hi - lo) / cells
    ncell = cells ** g
    counts = np.zeros(ncell + 1, np.int64)
    for i in range(size):
        a0, b0 = _cell_range(center[i, 0], hw[i, 0], lo, w, cells)
        a1, b1 = (0, 0) if g == 1 else _cell_range(center[i, 1], hw[i, 1], lo, w, cells)
        for u in range(a0, b0 + 1):
            for v in range(a1, b1 + 1):
                counts[u * (cells if g == 2 else 1) + v + 1] += 1
    off = np.cumsum(counts)
    fill = off[:-1].copy()
    idx = np.empty(off[-1], np.int64)
    for i in range(size):
        a0, b0 = _cell_range(center[i, 0], hw[i, 0], lo, w, cells)
        a1, b1 = (0, 0) if g == 1 else _cell_range(center[i, 1], hw[i, 1], lo, w, cells)
        for u in range(a0, b0 + 1):
            for v in range(a1, b1 + 1):
                c = u * (cells if g == 2 else 1) + v
                idx[fill[c]] = i
                fill[c] += 1
    return off, idx


@njit(cache=True)
def grid_cells(X, g, cells, lo, hi):
    """Grid cell of each state X (B, n) (clipped to the grid), (B,) int."""
    w = (hi - lo) / cells
    out = np.empty(X.shape[0], np.int64)
    for b in range(X.shape[0]):
        u = min(max(int(np.floor((X[b, 0] - lo) / w)), 0), cells - 1)
        v = 0 if g == 1 else min(max(int(np.floor((X[b, 1] - lo) / w)), 0), cells - 1)
        out[b] = u * (cells if g == 2 else 1) + v
    return out


# -- quadratic-form matching: d^2(x) = phi(x) . q_i, phi(x) = (x_j x_k (j <= k), x, 1)
def quad_coefficients(center: np.ndarray, inv: np.ndarray) -> np.ndarray:
    """q (C, F), F = n(n+1)/2 + n + 1, with d^2 = q_i . phi(x) for Q_i = inv_i^T inv_i."""
    return form_coefficients(center, np.einsum('crj,crk->cjk', inv, inv))


def form_coefficients(center: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """q (C, F) with (x - c_i)^T Q_i (x - c_i) = q_i . phi(x):
    x^T Q x - 2 (Q c)^T x + c^T Q c; center (C, n), Q (C, n, n) symmetric."""
    n = center.shape[1]
    j, k = np.triu_indices(n)
    quad = Q[:, j, k] * np.where(j == k, 1.0, 2.0)
    Qc = np.einsum('cjk,ck->cj', Q, center)
    const = np.einsum('cj,cj->c', center, Qc)
    return np.ascontiguousarray(np.concatenate([quad, -2.0 * Qc, const[:, None]], 1))


_TRIU: dict = {}


def features(X: np.ndarray) -> np.ndarray:
    """phi (B, F) of states X (B, n)."""
    n = X.shape[1]
    if n not in _TRIU:
        _TRIU[n] = np.triu_indices(n)
    j, k = _TRIU[n]
    return np.ascontiguousarray(np.concatenate([X[:, j] * X[:, k], X, np.ones((len(X), 1))], 1))


@njit(cache=True, nogil=True)
def predict_quad_serial(Phi, X, variant, coefT, fit, Wtab, x0, out, covered):
    """Eq. (2) over all classifiers with the quadratic-form match test (small batches);
    coefT (F, C): d^2 of all classifiers accumulates feature by feature (SIMD over C)."""
    B, F = Phi.shape
    C = coefT.shape[1]
    n, m = X.shape[1], out.shape[1]
    stride = (n + 1) * m
    d2 = np.empty(C)
    for b in range(B):
        k = variant[b]
        d2[:] = 0.0
        for f in range(F):
            pf = Phi[b, f]
            for i in range(C):
                d2[i] += coefT[f, i] * pf
        for o in range(m):
            out[b, o] = 0.0
        fsum = 0.0
        for i in range(C):
            if d2[i] >= 1.0:
                continue
            fi = fit[i]
            fsum += fi
            base = i * stride
            for o in range(m):
                out[b, o] += fi * x0 * Wtab[k, base + o]
            for j in range(n):
                xj = fi * X[b, j]
                row = base + (j + 1) * m
                for o in range(m):
                    out[b, o] += xj * Wtab[k, row + o]
        covered[b] = fsum > 0.0
        if fsum > 0.0:
            for o in range(m):
                out[b, o] /= fsum


@njit(cache=True, nogil=True)
def _mask(D2, fit, fsum):
    """D2 (r, C) <- fit where d^2 < 1 else 0, in place; fsum (r,) row sums. One thread:
    numba threads beside OpenBLAS's oversubscribe the cores."""
    for r in range(D2.shape[0]):
        acc = 0.0
        for i in range(D2.shape[1]):
            v = fit[i] if D2[r, i] < 1.0 else 0.0
            D2[r, i] = v
            acc += v
        fsum[r] = acc


def predict_gemm(Phi, X, variant, coefT, fit, Wtab, x0, m, chunk=256):
    """Eq. (2) as matrix products (large batches): per chunk of states (sorted by variant),
    D2 = Phi coefT, M = fit [D2 < 1], G = M W_k per variant segment, Y = x~ . G / sum M.
    Returns (Y (B, m), covered (B,))."""
    B, n = X.shape
    C = coefT.shape[1]
    n1 = n + 1
    order = np.argsort(variant, kind='stable')
    out = np.zeros((B, m))
    covered = np.zeros(B, np.bool_)
    fsum = np.empty(chunk)
    for s in range(0, B, chunk):
        rows = order[s:s + chunk]
        r = len(rows)
        M = Phi[rows] @ coefT
        _mask(M, fit, fsum[:r])
        v = variant[rows]
        cut = np.flatnonzero(np.diff(v)) + 1
        G = np.empty((r, n1 * m))
        for a, b in zip(np.r_[0, cut], np.r_[cut, r]):
            G[a:b] = M[a:b] @ Wtab[v[a]].reshape(C, n1 * m)
        Xt = np.concatenate([np.full((r, 1), x0), X[rows]], 1)
        Y = np.einsum('rj,rjm->rm', Xt, G.reshape(r, n1, m))
        ok = fsum[:r] > 0
        out[rows[ok]] = Y[ok] / fsum[:r][ok, None]
        covered[rows] = ok
    return out, covered

