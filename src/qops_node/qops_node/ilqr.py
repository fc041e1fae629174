"""iLQR / iLQG backward pass (Li & Todorov 2005, Tassa et al. 2012) with boxed controls.

`backward_pass` (any state/control size) solves the local LQ problem of one iLQR iteration
with the controls boxed in [lo, hi] by the clamped-gains active-set method of Tassa et al.
(2014): the Newton step is solved on the free controls, the controls that hit a bound are
clamped and get zero feedback gain. Levenberg-Marquardt regularisation mu I is added to
Quu. The arm's problems and the full solver loop are in arm_ilqr.py.
"""
from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, fastmath=True)
def _chol_inplace(A, n):
    """Lower Cholesky factor of A[:n, :n] in place; False if not positive definite."""
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if s <= 1e-12:
            return False
        d = np.sqrt(s)
        A[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / d
    return True


@numba.njit(cache=True, fastmath=True)
def _chol_solve(L, b, n):
    """Solve (L L^T) x = b[:n] in place (b overwritten by x)."""
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * b[k]
        b[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, n):
            s -= L[k, i] * b[k]
        b[i] = s / L[i, i]


@numba.njit(cache=True, fastmath=True)
def backward_pass(N, fx, fu, lx, lxx, lu, luu, lux, U, lo, hi, mu, k, K):
    """Riccati sweep of one iLQR iteration over steps N-1..0, generic sizes n, m.

    fx (>=N, n, n), fu (>=N, n, m) dynamics Jacobians; lx (>=N+1, n), lxx (>=N+1, n, n),
    lu (>=N, m), luu (>=N, m, m), lux (>=N, m, n) cost derivatives (index N = terminal);
    U (>=N, m) current controls, boxed in [lo, hi] (m,); mu >= 0 regularisation.
    Writes the feed-forward steps k (N, m) and gains K (N, m, n). Returns
    (ok, dV1, dV2): ok False if a Quu was not positive definite; the expected cost change
    of a step of size a is a dV1 + a^2 dV2."""
    n = fx.shape[1]
    m = fu.shape[2]
    Vx = lx[N].copy()
    Vxx = lxx[N].copy()
    Qx = np.empty(n)
    Qu = np.empty(m)
    Qxx = np.empty((n, n))
    Quu = np.empty((m, m))
    Qux = np.empty((m, n))
    VF = np.empty((n, n))
    VG = np.empty((n, m))
    L = np.empty((m, m))
    rhs = np.empty(m)
    du = np.empty(m)
    free = np.empty(m, dtype=np.bool_)
    idx = np.empty(m, dtype=np.int64)
    dV1 = 0.0
    dV2 = 0.0
    for h in range(N - 1, -1, -1):
        A = fx[h]
        B = fu[h]
        for i in range(n):
            s = lx[h, i]
            for j in range(n):
                s += A[j, i] * Vx[j]
            Qx[i] = s
        for i in range(m):
            s = lu[h, i]
            for j in range(n):
                s += B[j, i] * Vx[j]
            Qu[i] = s
        # VF = Vxx A, VG = Vxx B
        for i in range(n):
            for j in range(n):
                s = 0.0
                for l in range(n):
                    s += Vxx[i, l] * A[l, j]
                VF[i, j] = s
            for j in range(m):
                s = 0.0
                for l in range(n):
                    s += Vxx[i, l] * B[l, j]
                VG[i, j] = s
        for i in range(n):
            for j in range(n):
                s = lxx[h, i, j]
                for l in range(n):
                    s += A[l, i] * VF[l, j]
                Qxx[i, j] = s
        for i in range(m):
            for j in range(m):
                s = luu[h, i, j]
                for l in range(n):
                    s += B[l, i] * VG[l, j]
                Quu[i, j] = s
            for j in range(n):
                s = lux[h, i, j]
                for l in range(n):
                    s += B[l, i] * VF[l, j]
                Qux[i, j] = s
        # box-constrained Newton step: clamp the controls that leave the box, re-solve
        for i in range(m):
            free[i] = True
            du[i] = 0.0
        nf = 0
        for it in range(m + 1):
            nf = 0
            for i in range(m):
                if free[i]:
                    idx[nf] = i
                    nf += 1
            if nf == 0:
                break
            for a in range(nf):
                ia = idx[a]
                for b in range(nf):
                    L[a, b] = Quu[ia, idx[b]]
                L[a, a] += mu
                s = -Qu[ia]
                for j in range(m):
                    if not free[j]:
                        s -= Quu[ia, j] * du[j]
                rhs[a] = s
            if not _chol_inplace(L, nf):
                return False, 0.0, 0.0
            _chol_solve(L, rhs, nf)
            changed = False
            for a in range(nf):
                ia = idx[a]
                v = rhs[a]
                if U[h, ia] + v < lo[ia]:
                    du[ia] = lo[ia] - U[h, ia]
                    free[ia] = False
                    changed = True
                elif U[h, ia] + v > hi[ia]:
                    du[ia] = hi[ia] - U[h, ia]
                    free[ia] = False
                    changed = True
                else:
                    du[ia] = v
            if not changed:
                break
        for i in range(m):
            k[h, i] = du[i]
            for j in range(n):
                K[h, i, j] = 0.0
        nf = 0
        for i in range(m):
            if free[i]:
                idx[nf] = i
                nf += 1
        if nf > 0:
            # gains on the final free set: K_f = -Quu_ff^-1 Qux_f, clamped rows stay 0
            for a in range(nf):
                for b in range(nf):
                    L[a, b] = Quu[idx[a], idx[b]]
                L[a, a] += mu
            if not _chol_inplace(L, nf):
                return False, 0.0, 0.0
            for j in range(n):
                for a in range(nf):
                    rhs[a] = -Qux[idx[a], j]
                _chol_solve(L, rhs, nf)
                for a in range(nf):
                    K[h, idx[a], j] = rhs[a]
        # value function update (unregularised Q)
        kh = k[h]
        Kh = K[h]
        for i in range(m):
            dV1 += kh[i] * Qu[i]
            s = 0.0
            for j in range(m):
                s += Quu[i, j] * kh[j]
            dV2 += 0.5 * kh[i] * s
        for i in range(n):
            s = Qx[i]
            for a in range(m):
                t = Qu[a]
                for b in range(m):
                    t += Quu[a, b] * kh[b]
                s += Kh[a, i] * t + Qux[a, i] * kh[a]
            Vx[i] = s
        for i in range(n):
            for j in range(n):
                s = Qxx[i, j]
                for a in range(m):
                    t = Qux[a, j]
                    for b in range(m):
                        t += Quu[a, b] * Kh[b, j]
                    s += Kh[a, i] * t + Qux[a, i] * Kh[a, j]
                Vxx[i, j] = s
        for i in range(n):
            for j in range(i + 1, n):
                v = 0.5 * (Vxx[i, j] + Vxx[j, i])
                Vxx[i, j] = v
                Vxx[j, i] = v
    return True, dV1, dV2
