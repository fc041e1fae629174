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

from .conditions import sq_distance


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


@njit(cache=True)
def _one(X, b, k, off, idx, g, center, inv, hw, fit, Wtab, x0, out):
    """Eq. (2) for state b with weights Wtab[k]; returns coverage."""
    n = X.shape[1]
    m = out.shape[1]
    stride = (n + 1) * m
    for o in range(m):
        out[b, o] = 0.0
    fsum = 0.0
    for p in range(off[g], off[g + 1]):
        i = idx[p]
        ok = True
        for j in range(n):
            if abs(X[b, j] - center[i, j]) > hw[i, j]:
                ok = False
                break
        if not ok or sq_distance(X[b], center[i], inv[i]) >= 1.0:
            continue
        f = fit[i]
        fsum += f
        base = i * stride
        for o in range(m):
            v = x0 * Wtab[k, base + o]
            for j in range(n):
                v += Wtab[k, base + (j + 1) * m + o] * X[b, j]
            out[b, o] += f * v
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


@njit(cache=True)
def predict_serial(X, group, variant, off, idx, center, inv, hw, fit, Wtab, x0, out, covered):
    """Same as predict_parallel, one thread (small batches: no thread start-up)."""
    for b in range(X.shape[0]):
        covered[b] = _one(X, b, variant[b], off, idx, group[b], center, inv, hw, fit, Wtab,
                          x0, out)
