"""Steady-state GA in the match set (XCSF): tournament selection of two parents, uniform
crossover and mutation of their conditions, offspring error/fitness from the parents,
GA subsumption, insertion (deletion under N is done by the caller afterwards)."""
from __future__ import annotations

from numba import njit

from .conditions import crossover, mutate, set_shape
from .config import H_ERRRED, H_FITRED, H_GASUB, H_RLS0, H_TOUR
from .population import copy_row, new_row, remove_row, subsumes
from .predictions import reset_gain


@njit(cache=True)
def tournament(pop, hp, rng, mset, k) -> int:
    """Each micro-classifier of the match set mset[:k] enters with probability tau; the
    entrant of highest micro-fitness (fit / num) wins (uniform pick if none entered)."""
    num, fit = pop[8], pop[11]
    tau = hp[H_TOUR]
    best, best_f = -1, -1.0
    for p in range(k):
        i = mset[p]
        if rng.random() < 1.0 - (1.0 - tau) ** num[i]:
            f = fit[i] / num[i]
            if f > best_f:
                best, best_f = i, f
    if best < 0:
        best = mset[rng.integers(0, k)]
    return best


@njit(cache=True)
def _settle(pop, hp, c, p1, p2):
    """Offspring row c: subsumed by a parent (then removed) or kept (micro + 1)."""
    num, meta = pop[8], pop[14]
    if hp[H_GASUB] > 0.5:
        for p in (p1, p2):
            if subsumes(pop, hp, p, pop[0][c], pop[4][c]):
                num[p] += 1
                meta[1] += 1
                remove_row(pop, c)
                return
    meta[1] += 1


@njit(cache=True)
def run_ga(pop, hp, rng, mset, k, t):
    """One GA event in the match set mset[:k] at time t: two offspring."""
    center, stretch, angles, inv, fwd, hw, W, P = pop[:8]
    num, exp, err, fit, ss, stamp = pop[8], pop[9], pop[10], pop[11], pop[12], pop[13]
    p1 = tournament(pop, hp, rng, mset, k)
    p2 = tournament(pop, hp, rng, mset, k)
    c1 = new_row(pop)
    copy_row(pop, p1, c1)
    c2 = new_row(pop)
    copy_row(pop, p2, c2)
    e1, e2 = err[p1], err[p2]
    f1, f2 = fit[p1] / num[p1], fit[p2] / num[p2]
    crossed = crossover(hp, rng, center[c1], stretch[c1], angles[c1],
                        center[c2], stretch[c2], angles[c2])
    if crossed:
        e1 = e2 = 0.5 * (e1 + e2)
        f1 = f2 = 0.5 * (f1 + f2)
    for c, e, f in ((c1, e1, f1), (c2, e2, f2)):
        if crossed:
            set_shape(stretch[c], angles[c], inv[c], fwd[c], hw[c])
        mutate(hp, rng, center[c], stretch[c], angles[c], fwd[c])
        set_shape(stretch[c], angles[c], inv[c], fwd[c], hw[c])
        num[c] = 1
        exp[c] = 0
        stamp[c] = t
        err[c] = hp[H_ERRRED] * e
        fit[c] = hp[H_FITRED] * f
        reset_gain(P[c], hp[H_RLS0])
    # c2 is the last row: settle it first so that removing c1 cannot move an unsettled row
    _settle(pop, hp, c2, p1, p2)
    _settle(pop, hp, c1, p1, p2)
