"""Eq. (2) for states that come in groups sharing their leading inputs (the target q* of an
episode): the match test sliced per group, matrix products per group, then the predictions
in the weight table's order.

Slicing. Write Q = [[Qaa, Qab], [Qba, Qbb]] for a classifier's shape (d^2 = (x - c)^T Q (x - c)
< 1 matches), a = x[:g] the fixed inputs, b = x[g:] the f free ones. Then
d^2 = dmin + (b - b*)^T Qbb (b - b*) with the Schur complement S = Qaa - Qab Qbb^-1 Qba,
dmin = (a - ca)^T S (a - ca) and b* = cb - Qbb^-1 Qba (a - ca): in group a only classifiers
with dmin < 1 can match, and they match b iff phi(b) . q < 1, q the coefficients of the
quadratic form (b - b*)^T Qbb / (1 - dmin) (b - b*) (15 for f = 4, not 28; about 70% of the
classifiers of the arm policy are candidates of a target).

Two passes. (1) per group (its coefficient block stays in cache): its states cut into chunks
of at most CHUNK nearby states (a k-d split); each chunk screened as a whole (`_screen`:
bounding boxes and a norm bound in single precision, exact in keeping every candidate that
matches one of its states; of ~3,600 candidates ~130 pass early in CEPS episodes,
~1,000-1,400 late), then D2 = Phi_chunk @ coef_passed, one BLAS product, and each state's matched
candidates, in ascending order; (2) per segment of
states that share a weight row (variant), at most SEGMENT states: their (classifier,
state) pairs in classifier order (a counting sort), so each weight block of the row is
read once, in memory order, instead of ~40 scattered blocks per state (pass 2 was bound by
memory latency). Each state still sums its classifiers in ascending order: the result is
bit-identical to a per-state loop.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import scipy.linalg.cython_blas  # noqa: F401  (the BLAS behind numba's np.dot, for the limit)
from numba import njit, prange
from threadpoolctl import ThreadpoolController

from .batch_predict import add_prediction, form_coefficients
from .prefetch import prefetch

PAD = 16
"""Coefficients per candidate (15 for 4 free inputs, zero-padded)."""
HIT_CAP = 512
"""Matched candidates kept per state for pass 2 (a state with more is predicted in pass 1)."""
CHUNK = 32
"""States per screened chunk of pass 1 at most (nearby states of one group: one screen, one
matrix product against the candidates that pass it)."""
FREE = 4
"""Free inputs of the screen table (fewer are padded with zeros)."""
SCREEN = 3 * FREE + FREE * (FREE + 1) // 2
"""Rows of the screen table per candidate: b* (FREE), the half-widths of the ellipsoid's
bounding box (FREE), sqrt(A_jj) (FREE), A's upper triangle (off-diagonals doubled)."""
SLACK = 1e-3
"""Margin of the screen on d = sqrt(d^2) (covers its single-precision rounding)."""
SEGMENT = 1024
"""States per pass-2 task at most (a variant's states, split for parallelism)."""
PREFETCH = 8
"""Pass 2 prefetches the weight block of the classifier this many places ahead."""


@dataclass(frozen=True)
class SliceTable:
    """Group e's candidates are classifier rows cand[off[e]:off[e+1]]; their sliced
    quadratic-form coefficients (against features(b)) are the (PAD, C_e) block
    coef[PAD off[e] : PAD off[e+1]] (feature-major)."""

    g: int
    off: np.ndarray
    """(E + 1,) int64."""
    cand: np.ndarray
    """(P,) int64 classifier rows, ascending within a group."""
    coef: np.ndarray
    """(PAD P,) float64."""
    screen: np.ndarray
    """(SCREEN P,) float32: the chunk screen's data of each candidate (centre b* and
    matrix A of its sliced ellipsoid (b - b*)^T A (b - b*) < 1, its bounding box, sqrt(A_jj)),
    block screen[SCREEN off[e] : SCREEN off[e+1]] (SCREEN, C_e) per group."""

    def extend(self, other: 'SliceTable') -> 'SliceTable':
        """This table's groups, then other's (same g)."""
        return SliceTable(self.g, np.concatenate([self.off, self.off[-1] + other.off[1:]]),
                          np.concatenate([self.cand, other.cand]),
                          np.concatenate([self.coef, other.coef]),
                          np.concatenate([self.screen, other.screen]))


def slice_table(G: np.ndarray, center: np.ndarray, inv: np.ndarray) -> SliceTable:
    """SliceTable of groups G (E, g) for classifiers (center (C, n), inv (C, n, n))."""
    G = np.atleast_2d(np.asarray(G, dtype=np.float64))
    g = G.shape[1]
    f = center.shape[1] - g
    F = f * (f + 1) // 2 + f + 1
    if F > PAD or f > FREE:
        raise ValueError(f"{f} free inputs need {F} > {PAD} coefficients")
    Q = np.einsum('crj,crk->cjk', inv, inv)
    Qab, Qbb = Q[:, :g, g:], Q[:, g:, g:]
    K = np.linalg.solve(Qbb, np.swapaxes(Qab, 1, 2))          # Qbb^-1 Qba (C, f, g)
    S = Q[:, :g, :g] - Qab @ K
    off, cand, coef, screen = [0], [], [], []
    tj, tk = np.triu_indices(f)
    for a in G:
        da = a - center[:, :g]
        dmin = np.einsum('ci,cij,cj->c', da, S, da)
        sel = np.flatnonzero(dmin < 1.0)
        bstar = center[sel, g:] - np.einsum('cij,cj->ci', K[sel], da[sel])
        q = np.zeros((PAD, len(sel)))
        A = Qbb[sel] / (1.0 - dmin[sel])[:, None, None]
        q[:F] = form_coefficients(bstar, A).T
        off.append(off[-1] + len(sel))
        cand.append(sel)
        coef.append(q.ravel())
        scr = np.zeros((SCREEN, len(sel)), np.float32)
        scr[0:f] = bstar.T
        scr[FREE:FREE + f] = np.sqrt(np.diagonal(np.linalg.inv(A), axis1=1, axis2=2)).T
        scr[2 * FREE:2 * FREE + f] = np.sqrt(np.diagonal(A, axis1=1, axis2=2)).T
        tri = (A[:, tj, tk] * np.where(tj == tk, 1.0, 2.0)).T
        rows = [3 * FREE + j * FREE - j * (j - 1) // 2 + (k - j) for j, k in zip(tj, tk)]
        scr[rows] = tri
        screen.append(scr.ravel())
    return SliceTable(g, np.asarray(off, np.int64), np.concatenate(cand).astype(np.int64),
                      np.ascontiguousarray(np.concatenate(coef)),
                      np.ascontiguousarray(np.concatenate(screen)))


@njit(cache=True, nogil=True)
def _features(X, g, Phi):
    """Phi (B, PAD) <- (b_j b_k (j <= k), b, 1, 0...) of the free inputs b = X[:, g:]."""
    f = X.shape[1] - g
    for r in range(X.shape[0]):
        p = 0
        for j in range(f):
            for k in range(j, f):
                Phi[r, p] = X[r, g + j] * X[r, g + k]
                p += 1
        for j in range(f):
            Phi[r, p + j] = X[r, g + j]
        Phi[r, p + f] = 1.0
        for q in range(p + f + 1, Phi.shape[1]):
            Phi[r, q] = 0.0


@njit(cache=True, nogil=True)
def _predict_one(s, X, k, hits, nh, cand, fit, Wtab, x0, out):
    """out[s] <- Eq. (2) over the matched candidates hits[:nh] with weights Wtab[k]."""
    m = out.shape[1]
    for o in range(m):
        out[s, o] = 0.0
    fsum = 0.0
    for h in range(nh):
        c = cand[hits[h]]
        fsum += fit[c]
        add_prediction(out, s, X, Wtab, k, c, fit[c], x0)
    if fsum > 0.0:
        for o in range(m):
            out[s, o] /= fsum
    return fsum > 0.0


@njit(inline='always')
def _span(X, idx, lo, hi, col):
    """(min, max) of X[idx[lo:hi], col]."""
    mn, mx = np.inf, -np.inf
    for r in range(lo, hi):
        v = X[idx[r], col]
        mn = min(mn, v)
        mx = max(mx, v)
    return mn, mx


@njit(cache=True, nogil=True)
def _kd_chunks(idx, X, g, cap, starts):
    """Reorder the states idx in place into runs of at most cap states that lie close in
    their free inputs X[:, g:] (recursive median split along the widest input); the runs'
    starts go into starts, in order. Returns their count."""
    f = X.shape[1] - g
    stack = np.empty((128, 2), np.int64)        # depth-first: depth ~ log2(len / cap)
    stack[0, 0], stack[0, 1] = 0, len(idx)
    sp, nc = 1, 0
    while sp > 0:
        sp -= 1
        lo, hi = stack[sp, 0], stack[sp, 1]
        if hi - lo <= cap:
            starts[nc] = lo
            nc += 1
            continue
        best, wide = 0, -1.0
        for j in range(f):
            mn, mx = _span(X, idx, lo, hi, g + j)
            if mx - mn > wide:
                best, wide = j, mx - mn
        sub = idx[lo:hi].copy()
        key = np.empty(hi - lo)
        for r in range(hi - lo):
            key[r] = X[sub[r], g + best]
        o = np.argsort(key)
        for r in range(hi - lo):
            idx[lo + r] = sub[o[r]]
        mid = (lo + hi) // 2
        stack[sp, 0], stack[sp, 1] = mid, hi
        stack[sp + 1, 0], stack[sp + 1, 1] = lo, mid
        sp += 2
    return nc


@njit(cache=True, nogil=True)
def _screen(X, g, idx, r0, r1, T, keep, surv):
    """Candidates (columns of the screen block T (SCREEN, C)) that may match a state of the
    chunk idx[r0:r1] into surv; returns their count. The chunk's free inputs lie in a box
    of centre c and half-widths rho. A candidate is dropped when its bounding box misses
    that box, or when q(c) >= (1 + sum_j rho_j sqrt(A_jj))^2: d = sqrt(q) is a norm of
    b - b*, so d(b) >= d(c) - sum_j rho_j sqrt(A_jj) in the box."""
    f, C = X.shape[1] - g, T.shape[1]
    c = np.zeros(FREE, np.float32)
    rho = np.zeros(FREE, np.float32)
    for j in range(f):
        mn, mx = _span(X, idx, r0, r1, g + j)
        c[j] = 0.5 * (mn + mx)
        rho[j] = 0.5 * (mx - mn) * (1.0 + 1e-6) + 1e-6 * (1.0 + abs(mn) + abs(mx))
    c0, c1, c2, c3 = c[0], c[1], c[2], c[3]
    h0, h1, h2, h3 = rho[0], rho[1], rho[2], rho[3]
    B0, B1, B2, B3, W0, W1, W2, W3, R0, R1, R2, R3 = (T[0], T[1], T[2], T[3], T[4], T[5],
                                                      T[6], T[7], T[8], T[9], T[10], T[11])
    A00, A01, A02, A03, A11, A12, A13, A22, A23, A33 = (T[12], T[13], T[14], T[15], T[16],
                                                        T[17], T[18], T[19], T[20], T[21])
    one = np.float32(1.0 + SLACK)
    for i in range(C):         # no branches: vectorised
        d0, d1, d2, d3 = c0 - B0[i], c1 - B1[i], c2 - B2[i], c3 - B3[i]
        inside = ((abs(d0) <= W0[i] + h0) & (abs(d1) <= W1[i] + h1)
                  & (abs(d2) <= W2[i] + h2) & (abs(d3) <= W3[i] + h3))
        q = (d0 * (A00[i] * d0 + A01[i] * d1 + A02[i] * d2 + A03[i] * d3)
             + d1 * (A11[i] * d1 + A12[i] * d2 + A13[i] * d3)
             + d2 * (A22[i] * d2 + A23[i] * d3) + d3 * A33[i] * d3)
        t = one + h0 * R0[i] + h1 * R1[i] + h2 * R2[i] + h3 * R3[i]
        keep[i] = inside & (q < t * t)
    words = keep.view(np.uint64)
    n = 0
    for w in range((C + 7) // 8):
        if words[w] == 0:
            continue
        for i in range(8 * w, min(8 * w + 8, C)):
            surv[n] = i
            n += keep[i]
    return n


@njit(cache=True, nogil=True)
def _match_group(e, Phi, order, gstart, g, off, cand, coef, screen, X, variant, fit, Wtab, x0,
                 hits, nhit, out, covered):
    """Pass 1 for group e: matched candidates of its states order[gstart[e]:gstart[e+1]]
    (reordered in place into chunks of nearby states, each screened as a whole)."""
    a, b = gstart[e], gstart[e + 1]
    c0 = off[e]
    C = off[e + 1] - c0
    if a == b or C == 0:
        for t in range(a, b):
            nhit[order[t]] = 0
        return
    cT = coef[PAD * c0:PAD * (c0 + C)].reshape(PAD, C)
    T = screen[SCREEN * c0:SCREEN * (c0 + C)].reshape(SCREEN, C)
    idx = order[a:b]
    starts = np.empty(b - a, np.int64)
    nc = _kd_chunks(idx, X, g, CHUNK, starts)
    cap = hits.shape[1]
    P = np.empty((CHUNK, PAD))
    surv = np.empty(C, np.int64)
    cS = np.empty(PAD * C)
    keep = np.zeros(8 * ((C + 7) // 8), np.uint8)
    spill = np.empty(C, np.int64)
    words = np.zeros((C + 7) // 8, np.uint64)
    mask = words.view(np.uint8)         # d^2 < 1 as bytes: a loop without branches (SIMD)
    for ch in range(nc):
        r0 = starts[ch]
        r1 = starts[ch + 1] if ch + 1 < nc else b - a
        n1 = _screen(X, g, idx, r0, r1, T, keep, surv)
        if n1 == 0:
            for r in range(r0, r1):
                nhit[idx[r]] = 0
            continue
        cs = cS[:PAD * n1].reshape(PAD, n1)
        for p in range(PAD):
            for k in range(n1):
                cs[p, k] = cT[p, surv[k]]
        for r in range(r0, r1):
            P[r - r0] = Phi[idx[r]]
        D2 = np.dot(P[:r1 - r0], cs)
        nw = (n1 + 7) // 8
        for i in range(n1, 8 * nw):
            mask[i] = 0
        for r in range(r0, r1):
            s = idx[r]
            d2 = D2[r - r0]
            for i in range(n1):
                mask[i] = d2[i] < 1.0
            nh = 0
            for w in range(nw):             # matches are rare: 8 candidates per test
                if words[w] == 0:
                    continue
                for i in range(8 * w, 8 * w + 8):
                    if not mask[i]:
                        continue
                    if nh < cap:
                        hits[s, nh] = c0 + surv[i]
                    else:
                        if nh == cap:
                            spill[:cap] = hits[s]
                        spill[nh] = c0 + surv[i]
                    nh += 1
            if nh > cap:            # too many to keep: predict now
                covered[s] = _predict_one(s, X, variant[s], spill, nh, cand, fit, Wtab, x0,
                                          out)
                nhit[s] = -1
            else:
                nhit[s] = nh


@njit(parallel=True, cache=True)
def _pass1(Phi, order, gstart, g, off, cand, coef, screen, X, variant, fit, Wtab, x0, hits,
           nhit, out, covered):
    for e in prange(len(gstart) - 1):
        _match_group(e, Phi, order, gstart, g, off, cand, coef, screen, X, variant, fit, Wtab,
                     x0, hits, nhit, out, covered)


@njit(cache=True, nogil=True)
def _predict_segment(states, X, k, hits, nhit, cand, fit, Wtab, x0, out, covered, first):
    """Eq. (2) for `states` (all with weight row Wtab[k], none spilled): their matched
    classifiers visited in ascending order (counting sort into `first` (C + 1,) scratch),
    the weight block PREFETCH classifiers ahead requested early (the blocks are scattered
    over the row: without it each waits for memory in turn)."""
    m, C = out.shape[1], len(first) - 1
    stride = (X.shape[1] + 1) * m
    first[:] = 0
    n = 0
    for s in states:
        for h in range(nhit[s]):
            first[cand[hits[s, h]] + 1] += 1
        n += nhit[s]
    used = np.empty(C, np.int64)        # the classifiers with owners, ascending
    nu = 0
    for c in range(C):
        if first[c + 1] > 0:
            used[nu] = c
            nu += 1
        first[c + 1] += first[c]
    owner = np.empty(n, np.int64)
    for s in states:       # states in order: a classifier's owners keep the state order
        for h in range(nhit[s]):
            c = cand[hits[s, h]]
            owner[first[c]] = s
            first[c] += 1
    for s in states:
        for o in range(m):
            out[s, o] = 0.0
    row = Wtab[k]
    lo = 0
    for u in range(nu):    # after the fill, first[c] is the end of classifier c's owners
        if u + PREFETCH < nu:
            base = used[u + PREFETCH] * stride
            for j in range(base, base + stride, 8):
                prefetch(row, j)
            prefetch(row, base + stride - 1)
        c = used[u]
        f = fit[c]
        hi = first[c]
        for p in range(lo, hi):
            add_prediction(out, owner[p], X, Wtab, k, c, f, x0)
        lo = hi
    for s in states:       # the fitness sum in the same (ascending) order as the weights
        tot = 0.0
        for h in range(nhit[s]):
            tot += fit[cand[hits[s, h]]]
        covered[s] = tot > 0.0
        if tot > 0.0:
            for o in range(m):
                out[s, o] /= tot


@njit(parallel=True, cache=True)
def _pass2(vorder, seg, X, variant, hits, nhit, cand, fit, Wtab, x0, out, covered):
    """Pass 2 over the segments vorder[seg[i]:seg[i+1]] (one variant each)."""
    for i in prange(len(seg) - 1):
        states = vorder[seg[i]:seg[i + 1]]
        first = np.empty(len(fit) + 1, np.int64)
        _predict_segment(states, X, variant[states[0]], hits, nhit, cand, fit, Wtab, x0,
                         out, covered, first)


def _segments(variant: np.ndarray, nhit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(vorder, seg): the unspilled states sorted by variant (stable), cut into segments
    of one variant and at most SEGMENT states."""
    keep = np.flatnonzero(nhit >= 0)
    vorder = keep[np.argsort(variant[keep], kind='stable')]
    v = variant[vorder]
    cuts = np.flatnonzero(np.diff(v)) + 1
    starts = np.concatenate([[0], cuts])
    ends = np.concatenate([cuts, [len(v)]])
    seg = [np.arange(a, b, SEGMENT) for a, b in zip(starts, ends)]
    seg = np.concatenate(seg + [np.array([len(v)])]) if len(v) else np.zeros(1, np.int64)
    return vorder, seg.astype(np.int64)


@njit(cache=True, nogil=True)
def _serial(Phi, order, gstart, g, off, cand, coef, screen, X, variant, fit, Wtab, x0, hits,
            nhit, out, covered):
    """Both passes on one thread (small batches: no thread start-up)."""
    for e in range(len(gstart) - 1):
        _match_group(e, Phi, order, gstart, g, off, cand, coef, screen, X, variant, fit, Wtab,
                     x0, hits, nhit, out, covered)
    for s in range(X.shape[0]):
        if nhit[s] >= 0:
            covered[s] = _predict_one(s, X, variant[s], hits[s], nhit[s], cand, fit, Wtab, x0,
                                      out)


_CONTROLLER: list = []
_WORK = threading.local()


def _hits_buffer(B: int, cap: int) -> np.ndarray:
    """(B, cap) int32 scratch for pass 1's matches, kept per thread and grown as needed: a
    fresh one costs a page fault per state (a row of 512 entries is about a page)."""
    buf = getattr(_WORK, 'hits', None)
    if buf is None or buf.shape[0] < B or buf.shape[1] != cap:
        buf = np.empty((B, cap), np.int32)
        _WORK.hits = buf
    return buf[:B]


def _one_blas_thread():
    """Context limiting BLAS to one thread (the controller is built once)."""
    if not _CONTROLLER:
        _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0].limit(limits=1, user_api='blas')


def _pass1_inputs(X, group, table, cap):
    """(features Phi, state order by group, group starts, hit buffer, hit counts) of pass 1."""
    B = len(X)
    Phi = np.empty((B, PAD))
    _features(X, table.g, Phi)
    group = np.ascontiguousarray(group, np.int64)
    order = np.argsort(group, kind='stable')
    gstart = np.searchsorted(group[order], np.arange(len(table.off)))
    return Phi, order, gstart, _hits_buffer(B, max(cap, 1)), np.zeros(B, np.int64)


def predict_sliced(X: np.ndarray, group: np.ndarray, table: SliceTable, fit: np.ndarray,
                   Wtab: np.ndarray, variant: np.ndarray, x0: float, n_out: int,
                   parallel: bool = True, hit_cap: int = HIT_CAP
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (2) of states X (B, n) in groups group (B,) of `table`, state b with weights
    Wtab[variant[b]] (K, D). Returns (Y_hat (B, m), covered (B,))."""
    if parallel:
        return _both_passes(X, group, table, fit, Wtab, variant, x0, n_out, hit_cap)[:2]
    B = len(X)
    Phi, order, gstart, hits, nhit = _pass1_inputs(X, group, table, hit_cap)
    out, covered = np.zeros((B, n_out)), np.zeros(B, np.bool_)
    _serial(Phi, order, gstart, table.g, table.off, table.cand, table.coef, table.screen, X,
            variant, fit, Wtab, x0, hits, nhit, out, covered)
    return out, covered


def _both_passes(X, group, table, fit, Wtab, variant, x0, n_out, hit_cap):
    """predict_sliced's parallel passes: (out, covered, hits, nhit), the match sets kept
    for another prediction of the same states (predict_sliced_line)."""
    B = len(X)
    Phi, order, gstart, hits, nhit = _pass1_inputs(X, group, table, hit_cap)
    out, covered = np.zeros((B, n_out)), np.zeros(B, np.bool_)
    with _one_blas_thread():    # numba's threads call BLAS: no threads inside it
        _pass1(Phi, order, gstart, table.g, table.off, table.cand, table.coef, table.screen,
               X, variant, fit, Wtab, x0, hits, nhit, out, covered)
    vorder, seg = _segments(variant, nhit)
    _pass2(vorder, seg, X, variant, hits, nhit, table.cand, fit, Wtab, x0, out, covered)
    return out, covered, hits, nhit


def predict_sliced_line(X: np.ndarray, group: np.ndarray, table: SliceTable, fit: np.ndarray,
                        Wtab: np.ndarray, variant: np.ndarray, scale: np.ndarray, x0: float,
                        n_out: int, hit_cap: int = HIT_CAP) -> np.ndarray:
    """A trial line's Y_hat (B, m): Eq. (2) with weights Wtab[0] + scale[b] Wtab[variant[b]],
    computed as predict_sliced with row 0 plus scale times predict_sliced with variant (the
    prediction is linear in the weights), bit for bit, but matching every state once."""
    B = len(X)
    out, covered, hits, nhit = _both_passes(X, group, table, fit, Wtab, variant, x0, n_out,
                                            hit_cap)
    zero = np.zeros(B, np.int64)
    out0 = np.zeros((B, n_out))
    vorder, seg = _segments(zero, nhit)
    _pass2(vorder, seg, X, zero, hits, nhit, table.cand, fit, Wtab, x0, out0, covered)
    spilled = np.flatnonzero(nhit < 0)   # predicted in pass 1 with their own row only
    if spilled.size:
        out0[spilled] = predict_sliced(X[spilled], group[spilled], table, fit, Wtab,
                                       zero[spilled], x0, n_out, True, hit_cap)[0]
    return out0 + np.asarray(scale, np.float64)[:, None] * out


def match_hits(X: np.ndarray, group: np.ndarray, table: SliceTable, fit: np.ndarray,
               cap: int = HIT_CAP) -> tuple[np.ndarray, np.ndarray]:
    """The match sets alone (pass 1) of states X (B, n) in groups group (B,) of `table`:
    hits (B, cap) rows of table.cand in ascending order, nhit (B,) how many (-1: more than
    cap, not listed)."""
    B = len(X)
    Phi, order, gstart, hits, nhit = _pass1_inputs(X, group, table, cap)
    size = int(table.cand.max()) + 1 if len(table.cand) else 1
    W = np.zeros((1, size * (X.shape[1] + 1)))   # the spilled states' unused prediction
    with _one_blas_thread():
        _pass1(Phi, order, gstart, table.g, table.off, table.cand, table.coef, table.screen,
               np.ascontiguousarray(X), np.zeros(B, np.int64), fit, W, 1.0, hits, nhit,
               np.zeros((B, 1)), np.zeros(B, np.bool_))
    return hits, nhit
