"""Match sets of many XCSF inputs as CSR (classifier, weight a_i = F_i / sum F) for the
policy gradient (ROS-free): the prediction's own sliced match test per target
(sliced_match.match_hits), the plain box + ellipsoid test for the rest."""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from . import sliced_match as sm
from .batch_predict import candidates as box_candidates
from .batch_predict import matches
from .xcsf import XCSF


@njit(parallel=True, cache=True)
def _match_count(Z, group, goff, gidx, center, inv, hw):
    S = Z.shape[0]
    cnt = np.zeros(S + 1, np.int64)
    for s in prange(S):
        g = group[s]
        c = 0
        for p in range(goff[g], goff[g + 1]):
            if matches(Z, s, gidx[p], center, inv, hw):
                c += 1
        cnt[s + 1] = c
    return np.cumsum(cnt)


@njit(parallel=True, cache=True)
def _match_fill(Z, group, goff, gidx, center, inv, hw, fit, moff, mcls, ma):
    for s in prange(Z.shape[0]):
        g = group[s]
        q = moff[s]
        fsum = 0.0
        for p in range(goff[g], goff[g + 1]):
            i = gidx[p]
            if matches(Z, s, i, center, inv, hw):
                mcls[q] = i
                ma[q] = fit[i]
                fsum += fit[i]
                q += 1
        for k in range(moff[s], q):
            ma[k] /= fsum


MATCH_BLOCK = 16384
"""States per block of the sliced match (its hit buffer is block x HIT_CAP)."""


def match_sets(model: XCSF, Z: np.ndarray, active: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Match sets of XCSF inputs Z (S, n) as CSR (offsets (S+1,), classifiers, weights
    a_i = F_i / sum F); states with active[s] False (outside the support) get none. Above
    2 inputs the match test is sliced per target (sliced_match: the prediction's own);
    a state matching more than HIT_CAP classifiers, and the 2-input case, take the plain
    test over the target's bounding-box candidates."""
    Z = np.ascontiguousarray(Z, dtype=np.float64)
    p, size = model.pop, model.pop.size
    center, inv, hw, fit = (np.ascontiguousarray(a) for a in model._tables())
    v, group = np.unique(np.ascontiguousarray(Z[:, :2]).view(np.complex128).ravel(),
                         return_inverse=True)
    G = v.view(np.float64).reshape(-1, 2)
    group = group.ravel().astype(np.int64)
    act = np.ones(len(Z), bool) if active is None else np.asarray(active, bool)
    plain = np.flatnonzero(act)
    if model.n_in > 2 and len(plain):
        table = model.candidates(G)[0]
        nh = np.zeros(len(Z), np.int64)
        cls_parts = []
        for a in range(0, len(plain), MATCH_BLOCK):
            rows = plain[a:a + MATCH_BLOCK]
            hits, nhit = sm.match_hits(Z[rows], group[rows], table, fit)
            nh[rows] = nhit
            keep = np.arange(hits.shape[1])[None, :] < nhit[:, None]
            cls_parts.append((rows, nhit, table.cand[hits[keep]]))
        plain = np.flatnonzero(act & (nh < 0))
    goff, gidx = box_candidates(G, p.center, p.hw, size)
    grp = np.full(len(Z), len(goff) - 1, np.int64)   # the empty group: no candidates
    grp[plain] = group[plain]
    goff = np.r_[goff, goff[-1]]
    moff = _match_count(Z, grp, goff, gidx, center, inv, hw)
    counts = np.diff(moff)
    if model.n_in > 2:
        for rows, nhit, _ in cls_parts:
            ok = nhit >= 0
            counts[rows[ok]] = nhit[ok]
    moff = np.r_[0, np.cumsum(counts)].astype(np.int64)
    mcls, ma = np.empty(moff[-1], np.int64), np.empty(moff[-1])
    _match_fill(Z, grp, goff, gidx, center, inv, hw, fit, moff, mcls, ma)   # plain states
    if model.n_in > 2:
        for rows, nhit, cls in cls_parts:
            ok = nhit >= 0
            n = nhit[ok]
            owner = np.repeat(np.arange(len(n)), n)
            dest = moff[rows[ok]][owner] + np.arange(len(owner)) - np.r_[0, np.cumsum(n)[:-1]][owner]
            mcls[dest] = cls
            f = fit[cls]
            ma[dest] = f / np.bincount(owner, weights=f, minlength=ok.sum())[owner]
    return moff, mcls, ma
