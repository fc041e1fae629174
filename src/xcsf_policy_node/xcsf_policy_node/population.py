"""Struct-of-arrays population of macro-classifiers, and its numba kernels (matching,
insertion, deletion under N, subsumption test).

Row i < size of every array is one macro-classifier: condition (center, stretch, angles and
the derived inv, fwd, hw of conditions.py), prediction (W, P of predictions.py), numerosity,
experience, error, fitness (macro: includes numerosity), match-set-size estimate, GA time
stamp. Capacity is N + 3 (the population may exceed N by the iteration's offspring until
deletion runs). Kernels receive `arrays()` (a tuple) so numba can type it.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .conditions import contains, n_angles
from .config import H_DELTA, H_EPS0, H_N, H_THDEL, H_THSUB

FLOAT_FIELDS = ('center', 'stretch', 'angles', 'inv', 'fwd', 'hw', 'W', 'P', 'err', 'fit',
                'setsize')
INT_FIELDS = ('num', 'exp', 'stamp')
FIELDS = FLOAT_FIELDS[:8] + ('num', 'exp', 'err', 'fit', 'setsize', 'stamp')
"""Order of the tuple `arrays()` (then `meta` = [size, micro, time])."""


class Population:
    """Classifiers of an XCSF with n inputs and m outputs; `size` macro-classifiers,
    `micro` = sum of numerosities <= max_size after every iteration."""

    def __init__(self, n_in: int, n_out: int, max_size: int):
        if n_in < 1 or n_out < 1 or max_size < 1:
            raise ValueError("n_in, n_out and max_size must be >= 1")
        self.n_in, self.n_out, self.max_size = int(n_in), int(n_out), int(max_size)
        C, n, m = self.max_size + 3, self.n_in, self.n_out
        self.center = np.zeros((C, n))
        self.stretch = np.ones((C, n))
        self.angles = np.zeros((C, n_angles(n)))
        self.inv = np.zeros((C, n, n))
        self.fwd = np.zeros((C, n, n))
        self.hw = np.zeros((C, n))
        self.W = np.zeros((C, n + 1, m))
        self.P = np.zeros((C, n + 1, n + 1))
        self.num = np.zeros(C, np.int64)
        self.exp = np.zeros(C, np.int64)
        self.err = np.zeros(C)
        self.fit = np.zeros(C)
        self.setsize = np.zeros(C)
        self.stamp = np.zeros(C, np.int64)
        self.meta = np.zeros(3, np.int64)

    @property
    def size(self) -> int:
        """Number of macro-classifiers."""
        return int(self.meta[0])

    @property
    def micro(self) -> int:
        """Sum of numerosities."""
        return int(self.meta[1])

    @property
    def time(self) -> int:
        """Learning iterations done."""
        return int(self.meta[2])

    def arrays(self) -> tuple:
        return tuple(getattr(self, f) for f in FIELDS) + (self.meta,)

    def view(self, name: str) -> np.ndarray:
        """Field `name` of the live classifiers, rows [0, size)."""
        return getattr(self, name)[:self.size]

    def state_dict(self) -> dict:
        """Live rows of every field (copies), for saving."""
        d = {f: self.view(f).copy() for f in FLOAT_FIELDS + INT_FIELDS}
        d['meta'] = self.meta.copy()
        return d

    @classmethod
    def from_state(cls, d: dict, max_size: int) -> 'Population':
        """Inverse of state_dict (shapes validated; ValueError if inconsistent)."""
        size = int(d['meta'][0])
        n, m = d['center'].shape[1], d['W'].shape[2]
        pop = cls(n, m, max_size)
        if size > pop.num.size:
            raise ValueError(f"population of {size} classifiers exceeds capacity {pop.num.size}")
        for f in FLOAT_FIELDS + INT_FIELDS:
            dst = getattr(pop, f)
            src = np.asarray(d[f])
            if src.shape != (size,) + dst.shape[1:]:
                raise ValueError(f"field {f}: shape {src.shape}, expected {(size,) + dst.shape[1:]}")
            dst[:size] = src
        pop.meta[:] = d['meta']
        if int(pop.num[:size].sum()) != pop.micro or np.any(pop.num[:size] < 1):
            raise ValueError("numerosities disagree with the population's micro size")
        return pop


@njit(cache=True)
def match_set(pop, x, out) -> int:
    """Indices of the classifiers matching x (n,) into out; returns their count."""
    center, inv, hw, meta = pop[0], pop[3], pop[5], pop[14]
    n = x.size
    k = 0
    for i in range(meta[0]):  # indexed in place: views per classifier cost more than the test
        inside = True
        for j in range(n):
            if abs(x[j] - center[i, j]) > hw[i, j]:
                inside = False
                break
        if not inside:
            continue
        d2 = 0.0
        for r in range(n):
            acc = 0.0
            for j in range(n):
                acc += inv[i, r, j] * (x[j] - center[i, j])
            d2 += acc * acc
        if d2 < 1.0:
            out[k] = i
            k += 1
    return k


@njit(cache=True)
def copy_row(pop, src, dst):
    """Row dst = row src in every field."""
    pop[0][dst] = pop[0][src]
    pop[1][dst] = pop[1][src]
    pop[2][dst] = pop[2][src]
    pop[3][dst] = pop[3][src]
    pop[4][dst] = pop[4][src]
    pop[5][dst] = pop[5][src]
    pop[6][dst] = pop[6][src]
    pop[7][dst] = pop[7][src]
    pop[8][dst] = pop[8][src]
    pop[9][dst] = pop[9][src]
    pop[10][dst] = pop[10][src]
    pop[11][dst] = pop[11][src]
    pop[12][dst] = pop[12][src]
    pop[13][dst] = pop[13][src]


@njit(cache=True)
def new_row(pop) -> int:
    """Append an empty slot (caller fills it, then adds its numerosity to meta[1])."""
    meta = pop[14]
    i = meta[0]
    meta[0] = i + 1
    return i


@njit(cache=True)
def remove_row(pop, i):
    """Drop row i (numerosity already accounted for) by moving the last row into it."""
    meta = pop[14]
    last = meta[0] - 1
    if i != last:
        copy_row(pop, last, i)
    meta[0] = last


@njit(cache=True)
def delete_one(pop, hp, rng):
    """Roulette-wheel deletion of one micro-classifier: vote = setsize x num, times
    mean fitness / micro-fitness when experienced (exp > theta_del) and unfit
    (micro-fitness < delta x mean micro-fitness)."""
    num, exp, fit, ss, meta = pop[8], pop[9], pop[11], pop[12], pop[14]
    size = meta[0]
    mean_f = 0.0
    for i in range(size):
        mean_f += fit[i]
    mean_f /= meta[1]
    votes = np.empty(size)
    tot = 0.0
    for i in range(size):
        v = ss[i] * num[i]
        f = fit[i] / num[i]
        if exp[i] > hp[H_THDEL] and f < hp[H_DELTA] * mean_f:
            v *= mean_f / max(f, 1e-300)
        tot += v
        votes[i] = tot
    r = rng.random() * tot
    i = 0
    while i < size - 1 and votes[i] <= r:
        i += 1
    num[i] -= 1
    meta[1] -= 1
    if num[i] == 0:
        remove_row(pop, i)


@njit(cache=True)
def enforce_limit(pop, hp, rng):
    """Delete micro-classifiers until sum(num) <= N."""
    meta = pop[14]
    while meta[1] > hp[H_N]:
        delete_one(pop, hp, rng)


@njit(cache=True)
def is_subsumer(pop, hp, i) -> bool:
    """Experienced (exp > theta_sub) and accurate (err < epsilon0)."""
    return pop[9][i] > hp[H_THSUB] and pop[10][i] < hp[H_EPS0]


@njit(cache=True)
def subsumes(pop, hp, i, c_spec, fwd_spec) -> bool:
    """Classifier i is a subsumer and its condition contains the given one."""
    return is_subsumer(pop, hp, i) and contains(pop[0][i], pop[3][i], c_spec, fwd_spec)
