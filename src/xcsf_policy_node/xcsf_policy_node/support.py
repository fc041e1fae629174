"""The demonstrations' support: the policy acts only near what it was taught.

An XCSF population covers the whole input box (the GA grows conditions where no sample
contradicts them), so its prediction far from the demonstrations is a linear
extrapolation: toward most targets outside the learning region the arm is driven into a
joint bound and held there, paying the effort term all episode long. `Support` holds the XCSF inputs of the training
samples, P (S, n), and a radius r [normalised input units]; a state z is inside when some
training input lies within Euclidean distance r of it. Outside, XCSFPolicy takes the
paper's default action (zeros), which costs no effort (the passive arm drifts).

The test is pruned like the policy's match: states come in groups sharing their leading g
inputs (the target q*), a group's candidates are the training inputs whose leading g inputs
lie within r of the group's, nearest first, and a state stops at its first hit.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit, prange

PARALLEL_FROM = 64
"""Batches from this size are tested on all threads."""


@njit(cache=True)
def _candidates(G, P, r2):
    """CSR (offsets (E+1,), indices) of the points P (S, n) whose first g coordinates lie
    within squared distance r2 of G[e] (E, g), each list nearest first."""
    E, g = G.shape
    off = np.zeros(E + 1, np.int64)
    lists = []
    for e in range(E):
        d = np.zeros(len(P))
        for j in range(len(P)):
            for k in range(g):
                t = P[j, k] - G[e, k]
                d[j] += t * t
        near = np.nonzero(d < r2)[0]
        lists.append(near[np.argsort(d[near], kind='mergesort')])
        off[e + 1] = off[e] + len(near)
    idx = np.empty(off[-1], np.int64)
    for e in range(E):
        idx[off[e]:off[e + 1]] = lists[e]
    return off, idx


@njit(cache=True, inline='always')
def _one(Z, b, g, off, idx, P, r2):
    n = Z.shape[1]
    for k in range(off[g], off[g + 1]):
        j = idx[k]
        d = 0.0
        for c in range(n):
            t = Z[b, c] - P[j, c]
            d += t * t
            if d >= r2:
                break
        if d < r2:
            return True
    return False


@njit(cache=True)
def _inside_serial(Z, group, off, idx, P, r2, out):
    for b in range(len(Z)):
        out[b] = _one(Z, b, group[b], off, idx, P, r2)


@njit(cache=True, parallel=True)
def _inside_parallel(Z, group, off, idx, P, r2, out):
    for b in prange(len(Z)):
        out[b] = _one(Z, b, group[b], off, idx, P, r2)


@dataclass
class Support:
    """Training inputs `points` (S, n) and `radius` r > 0 [normalised input units]."""

    points: np.ndarray
    radius: float
    lead: int = 2
    """Leading inputs shared by a group of states (the target q*)."""
    _r2: float = field(init=False, repr=False)

    def __post_init__(self):
        P = np.asarray(self.points, dtype=np.float64)
        if P.ndim != 2 or len(P) == 0 or not np.all(np.isfinite(P)):
            raise ValueError(f"support points must be a non-empty finite (S, n) array, "
                             f"got shape {P.shape}")
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"support radius must be finite and > 0, got {self.radius}")
        if not 1 <= self.lead <= P.shape[1]:
            raise ValueError(f"lead must be in [1, {P.shape[1]}], got {self.lead}")
        self.points = np.ascontiguousarray(np.unique(P, axis=0))
        self.radius, self._r2 = float(self.radius), float(self.radius) ** 2

    @property
    def n_in(self) -> int:
        return self.points.shape[1]

    def with_radius(self, radius: float) -> 'Support':
        return Support(self.points, radius, self.lead)

    def candidates(self, G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Candidate lists of the groups G (E, lead): CSR (offsets (E+1,), indices)."""
        G = np.ascontiguousarray(np.atleast_2d(G), dtype=np.float64)
        if G.shape[1] != self.lead:
            raise ValueError(f"groups must fix the {self.lead} leading inputs, got {G.shape}")
        return _candidates(G, self.points, self._r2)

    def inside(self, Z: np.ndarray, groups: tuple | None = None) -> np.ndarray:
        """(B,) bool: some training input within the radius of Z[b] (B, n). groups =
        (group (B,), offsets, indices) from candidates(); default: the distinct leading
        inputs of Z."""
        Z = np.ascontiguousarray(np.atleast_2d(Z), dtype=np.float64)
        if Z.shape[1] != self.n_in:
            raise ValueError(f"expected states (B, {self.n_in}), got {Z.shape}")
        if groups is None:
            G, inv = np.unique(Z[:, :self.lead], axis=0, return_inverse=True)
            groups = (inv.ravel(), *self.candidates(G))
        group, off, idx = groups
        out = np.empty(len(Z), np.bool_)
        kern = _inside_parallel if len(Z) >= PARALLEL_FROM else _inside_serial
        kern(Z, np.ascontiguousarray(group, np.int64), off, idx, self.points, self._r2, out)
        return out


def extend(off: np.ndarray, idx: np.ndarray, more: tuple) -> tuple[np.ndarray, np.ndarray]:
    """CSR lists (off, idx) followed by the lists `more` (off2, idx2) of further groups."""
    off2, idx2 = more
    return np.concatenate([off, off[-1] + off2[1:]]), np.concatenate([idx, idx2])
