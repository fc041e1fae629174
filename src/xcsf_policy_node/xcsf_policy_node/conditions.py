"""Rotating hyperellipsoid (Gaussian) conditions: centre c (n,), stretches s (n,), rotation
angles a (n(n-1)/2,) of successive Givens rotations (JavaXCSF's ConditionRotatingEllipsoid).

Forward map L = R diag(s) takes the unit ball onto the ellipsoid (x = c + L u); the inverse
A = diag(1/s) R^T gives the relative squared distance d^2(x) = ||A (x - c)||^2. Activity
phi(x) = exp(-d^2); a condition matches when phi > exp(-1), i.e. d^2 < 1. The axis-aligned
bounding box of the matching region has half-widths hw_j = sqrt(sum_k L_jk^2): a cheap
pre-test before the exact distance. All kernels are numba, one condition (or state) at a time.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .config import H_HI, H_LO, H_PMUT, H_PX, H_SCOV, H_SMIN

MATCH_ACTIVITY = float(np.exp(-1.0))
"""phi_0: activity threshold of the match set (d^2 < 1)."""


def n_angles(n: int) -> int:
    return n * (n - 1) // 2


@njit(cache=True)
def rotation(angles: np.ndarray, n: int) -> np.ndarray:
    """R (n, n) = product of Givens rotations G(i, j, a_k), pairs (i < j) in row-major order."""
    R = np.eye(n)
    k = 0
    for i in range(n):
        for j in range(i + 1, n):
            c, s = np.cos(angles[k]), np.sin(angles[k])
            for r in range(n):  # R <- R G, G acting on columns i, j
                ri, rj = R[r, i], R[r, j]
                R[r, i] = c * ri + s * rj
                R[r, j] = -s * ri + c * rj
            k += 1
    return R


@njit(cache=True)
def set_shape(stretch, angles, inv, fwd, hw):
    """Fill inv = diag(1/s) R^T, fwd = R diag(s) (n, n) and box half-widths hw (n,)."""
    n = stretch.size
    R = rotation(angles, n)
    for r in range(n):
        for k in range(n):
            fwd[r, k] = R[r, k] * stretch[k]
            inv[k, r] = R[r, k] / stretch[k]
    for r in range(n):
        acc = 0.0
        for k in range(n):
            acc += fwd[r, k] * fwd[r, k]
        hw[r] = np.sqrt(acc)


@njit(cache=True)
def sq_distance(x, center, inv):
    """d^2 = ||inv (x - center)||^2 for one state x (n,)."""
    n = x.size
    d2 = 0.0
    for r in range(n):
        acc = 0.0
        for k in range(n):
            acc += inv[r, k] * (x[k] - center[k])
        d2 += acc * acc
    return d2


@njit(cache=True)
def matches(x, center, inv, hw) -> bool:
    """Box pre-test, then d^2 < 1."""
    for k in range(x.size):
        if abs(x[k] - center[k]) > hw[k]:
            return False
    return sq_distance(x, center, inv) < 1.0


@njit(cache=True)
def cover(x, hp, rng, center, stretch, angles):
    """Covering: centre at x, stretches min + U x range (scaled by the input width),
    angles U[0, 2 pi)."""
    width = hp[H_HI] - hp[H_LO]
    for k in range(x.size):
        center[k] = x[k]
        stretch[k] = (hp[H_SMIN] + rng.random() * hp[H_SCOV]) * width
    for k in range(angles.size):
        angles[k] = rng.random() * 2.0 * np.pi


@njit(cache=True)
def crossover(hp, rng, c1, s1, a1, c2, s2, a2) -> bool:
    """Uniform crossover of centre, stretch and angle alleles (with probability p_crossover);
    returns whether it took place."""
    if rng.random() >= hp[H_PX]:
        return False
    for k in range(c1.size):
        if rng.random() < 0.5:
            c1[k], c2[k] = c2[k], c1[k]
    for k in range(s1.size):
        if rng.random() < 0.5:
            s1[k], s2[k] = s2[k], s1[k]
    for k in range(a1.size):
        if rng.random() < 0.5:
            a1[k], a2[k] = a2[k], a1[k]
    return True


@njit(cache=True)
def mutate(hp, rng, center, stretch, angles, fwd) -> None:
    """JavaXCSF mutation, each allele with probability p_mutation / (2n + n_angles):
    centre moved by fwd u, u ~ U[-1, 1) per mutated axis (relative to shape; clamped to the
    input box); stretch times U[0.5, 2]; angle +- U[0, pi/4). Stretches stay >= min_stretch."""
    n = center.size
    p = hp[H_PMUT] / (2 * n + angles.size)
    u = np.zeros(n)
    moved = False
    for k in range(n):
        if rng.random() < p:
            u[k] = 2.0 * rng.random() - 1.0
            moved = True
    if moved:
        for r in range(n):
            acc = 0.0
            for k in range(n):
                acc += fwd[r, k] * u[k]
            center[r] = min(max(center[r] + acc, hp[H_LO]), hp[H_HI])
    smin = hp[H_SMIN] * (hp[H_HI] - hp[H_LO])
    for k in range(n):
        if rng.random() < p:
            f = 1.0 + rng.random() if rng.random() < 0.5 else 1.0 - 0.5 * rng.random()
            stretch[k] = max(stretch[k] * f, smin)
    for k in range(angles.size):
        if rng.random() < p:
            ch = rng.random() * np.pi * 0.25
            angles[k] += ch if rng.random() < 0.5 else -ch
            if angles[k] < 0.0:
                angles[k] += 2.0 * np.pi
            elif angles[k] >= 2.0 * np.pi:
                angles[k] -= 2.0 * np.pi


@njit(cache=True)
def contains(c_gen, inv_gen, c_spec, fwd_spec) -> bool:
    """True if the general ellipsoid contains the 2n axis end points c_spec +- fwd_spec e_k of
    the specific one (JavaXCSF's isMoreGeneral test)."""
    n = c_gen.size
    p = np.empty(n)
    for k in range(n):
        for sign in (-1.0, 1.0):
            for r in range(n):
                p[r] = c_spec[r] + sign * fwd_spec[r, k]
            if sq_distance(p, c_gen, inv_gen) > 1.0 + 1e-9:  # identical shapes contain
                return False
    return True


def activity(X: np.ndarray, center: np.ndarray, inv: np.ndarray) -> np.ndarray:
    """phi (B, C) = exp(-d^2) of states X (B, n) for conditions center (C, n), inv (C, n, n);
    numpy reference implementation (tests, analysis)."""
    diff = X[:, None, :] - center[None]              # (B, C, n)
    z = np.einsum('crk,bck->bcr', inv, diff)
    return np.exp(-np.sum(z * z, -1))
