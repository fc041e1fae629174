"""The XCSF function approximator: fit(X, Y) by the XCSF learning loop (numba), batched
Eq. (2) prediction with a zero default where nothing matches, the prediction weights as
one flat vector theta, and prediction for many theta variants at once."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from numba import njit

from . import batch_predict as bp
from . import sliced_match as sm
from .conditions import cover, set_shape
from .config import (H_ALPHA, H_BETA, H_EPS0, H_ERR0, H_FIT0, H_LAMBDA, H_NU, H_RLS0, H_THGA,
                     H_X0, XCSFConfig)
from .ga import run_ga
from .population import Population, enforce_limit, match_set, new_row
from .predictions import extend, predict, reset_gain, rls_update
from .support import Support

SERIAL_BELOW = 64
"""Batches smaller than this are predicted on one thread."""
GEMM_FROM = 32
"""In more than 2 inputs, batches from this size are predicted as matrix products."""
GRID_CELLS = 32
"""Cells per axis of the grid index over the first (up to 2) inputs used by predict."""


@dataclass(frozen=True)
class Progress:
    """Training progress after `iteration` iterations."""

    iteration: int
    size: int
    """Macro-classifiers."""
    micro: int
    """Sum of numerosities."""
    mean_error: float
    """Mean absolute error of the system prediction on the samples since the last report."""


@njit(cache=True, nogil=True)
def _train(pop, hp, rng, X, Y, iters):
    """`iters` XCSF learning iterations on random samples of (X, Y); returns the summed
    mean-absolute system error (prediction before the update). A classifier's error is
    JavaXCSF's: sum over the outputs of |y - y_hat| after its RLS step."""
    center, stretch, angles, inv, fwd, hw, W, P = pop[:8]
    num, exp, err, fit, ss, stamp, meta = pop[8], pop[9], pop[10], pop[11], pop[12], \
        pop[13], pop[14]
    n, m = X.shape[1], Y.shape[1]
    mset = np.empty(num.size, np.int64)
    xt, yi, sysp = np.empty(n + 1), np.empty(m), np.empty(m)
    tmp_p, tmp_y = np.empty(n + 1), np.empty(m)
    kappa = np.empty(num.size)
    beta, eps0 = hp[H_BETA], hp[H_EPS0]
    err_sum = 0.0
    for _ in range(iters):
        meta[2] += 1
        t = meta[2]
        r = rng.integers(0, X.shape[0])
        x, y = X[r], Y[r]
        k = match_set(pop, x, mset)
        if k == 0:  # covering
            i = new_row(pop)
            cover(x, hp, rng, center[i], stretch[i], angles[i])
            set_shape(stretch[i], angles[i], inv[i], fwd[i], hw[i])
            W[i] = 0.0
            reset_gain(P[i], hp[H_RLS0])
            num[i], exp[i], stamp[i] = 1, 0, t
            err[i], fit[i], ss[i] = hp[H_ERR0], hp[H_FIT0], 1.0
            meta[1] += 1
            mset[0] = i
            k = 1
        extend(x, hp[H_X0], xt)
        n_micro = 0
        for p in range(k):
            n_micro += num[mset[p]]
        sysp[:] = 0.0
        fsum = 0.0
        acc_sum = 0.0
        for p in range(k):
            i = mset[p]
            predict(W[i], xt, yi)
            fsum += fit[i]
            for o in range(m):
                sysp[o] += fit[i] * yi[o]
            exp[i] += 1
            rls_update(W[i], P[i], xt, y, hp[H_LAMBDA], tmp_p, tmp_y)
            predict(W[i], xt, yi)          # JavaXCSF: error of the updated prediction,
            e = 0.0                        # summed over the outputs
            for o in range(m):
                e += abs(y[o] - yi[o])
            rate = max(beta, 1.0 / exp[i])  # MAM: running mean while exp < 1 / beta
            err[i] += rate * (e - err[i])
            ss[i] += rate * (n_micro - ss[i])
            kappa[p] = 1.0 if err[i] < eps0 else hp[H_ALPHA] * (err[i] / eps0) ** (-hp[H_NU])
            acc_sum += kappa[p] * num[i]
        e = 0.0
        for o in range(m):
            e += abs(y[o] - sysp[o] / fsum)
        err_sum += e / m
        ts = 0.0
        for p in range(k):
            i = mset[p]
            fit[i] += beta * (kappa[p] * num[i] / acc_sum - fit[i])
            ts += stamp[i] * num[i]
        if t - ts / n_micro > hp[H_THGA]:
            for p in range(k):
                stamp[mset[p]] = t
            run_ga(pop, hp, rng, mset, k, t)
        enforce_limit(pop, hp, rng)
    return err_sum


class XCSF:
    """XCSF with rotating hyperellipsoid conditions and RLS linear predictions.

    `support` (support.Support or None) is not used here: it travels with the population
    (population_file, merge) for the policy, which acts only inside it."""

    def __init__(self, n_in: int, n_out: int, config: XCSFConfig | None = None):
        self.config = config or XCSFConfig()
        self.n_in, self.n_out = int(n_in), int(n_out)
        self.pop = Population(self.n_in, self.n_out, self.config.max_size)
        self.support: Support | None = None
        self._hp = self.config.hp_vector()
        self._all = None
        self._quad_cache = None

    # -- learning
    def fit(self, X: np.ndarray, Y: np.ndarray, iterations: int | None = None,
            rng: np.random.Generator | int | None = None,
            callback: Callable[[Progress], None] | None = None,
            report_every: int = 1000) -> 'XCSF':
        """Learn Y (S, m) from X (S, n) (inputs inside the config's box) for `iterations`
        random samples (default config.iterations); continues from the current population.
        callback(Progress) is called every report_every iterations and at the end."""
        X = np.ascontiguousarray(X, dtype=np.float64)
        Y = np.ascontiguousarray(Y, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.n_in or Y.shape != (len(X), self.n_out):
            raise ValueError(f"expected X (S, {self.n_in}) and Y (S, {self.n_out}), "
                             f"got {X.shape} and {Y.shape}")
        if len(X) == 0 or not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
            raise ValueError("training data must be non-empty and finite")
        if not isinstance(rng, np.random.Generator):
            rng = np.random.default_rng(rng)
        total = self.config.iterations if iterations is None else int(iterations)
        done = 0
        while done < total:
            step = min(report_every, total - done)
            e = _train(self.pop.arrays(), self._hp, rng, X, Y, step)
            done += step
            if callback is not None:
                callback(Progress(self.pop.time, self.pop.size, self.pop.micro, e / step))
        self._all = None
        self._quad_cache = None
        return self

    # -- prediction
    def _tables(self):
        p, s = self.pop, self.pop.size
        return (p.center[:s], p.inv[:s], p.hw[:s], p.fit[:s])

    def candidates(self, G: np.ndarray) -> tuple:
        """Match data of groups of states sharing their leading g inputs G (E, g), for
        predict_with(groups=(group (B,), *candidates(G))): up to 2 inputs, CSR lists
        (offsets (E+1,), indices) of the classifiers whose bounding box contains G[e];
        above, (sliced_match.SliceTable,): the match test restricted to the free inputs."""
        G = np.ascontiguousarray(np.atleast_2d(G), dtype=np.float64)
        if self.n_in > 2:
            if G.shape[1] >= self.n_in:
                raise ValueError(f"groups fix {G.shape[1]} of {self.n_in} inputs")
            return (sm.slice_table(G, self.pop.view('center'), self.pop.view('inv')),)
        return bp.candidates(G, self.pop.center, self.pop.hw, self.pop.size)

    def _groups(self, X, groups):
        """Explicit groups, or the grid index over the first inputs (rebuilt after learning)."""
        if groups is not None:
            return groups
        key = (self.pop.time, self.pop.size)
        g = min(self.n_in, 2)
        lo, hi = self.config.input_low, self.config.input_high
        if self._all is None or self._all[0] != key:
            self._all = (key,) + bp.grid_index(self.pop.center, self.pop.hw, self.pop.size, g,
                                               GRID_CELLS, lo, hi)
        return bp.grid_cells(X, g, GRID_CELLS, lo, hi), self._all[1], self._all[2]

    def predict_with(self, X: np.ndarray, Wtab: np.ndarray, variant: np.ndarray,
                     groups: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Eq. (2) of states X (B, n) with weight table Wtab (K, D), state b using row
        variant[b]. groups = (group (B,), *candidates(G)) when the states come in groups
        sharing their leading inputs (episodes of one target: above 2 inputs, the sliced
        match test of sliced_match). Without groups: up to 2 inputs a grid index of bounding boxes, above 2 the quadratic-form
        test on all classifiers (matrix products from GEMM_FROM states on). Returns
        (Y_hat (B, m), covered (B,))."""
        X = np.ascontiguousarray(np.atleast_2d(X), dtype=np.float64)
        if X.shape[1] != self.n_in:
            raise ValueError(f"expected states (B, {self.n_in}), got {X.shape}")
        B = len(X)
        variant = np.ascontiguousarray(variant, np.int64)
        center, inv, hw, fit = self._tables()
        x0 = self.config.prediction_offset
        if self.n_in > 2 and groups is not None:
            group, table = groups
            return sm.predict_sliced(X, group, table, fit, Wtab, variant, x0, self.n_out,
                                     parallel=B >= SERIAL_BELOW)
        if self.n_in > 2:
            coefT = self._quad()
            if B >= GEMM_FROM:
                return bp.predict_gemm(bp.features(X), X, variant, coefT, fit, Wtab, x0,
                                       self.n_out)
            out, covered = np.empty((B, self.n_out)), np.empty(B, np.bool_)
            bp.predict_quad_serial(bp.features(X), X, variant, coefT, fit, Wtab, x0, out,
                                   covered)
            return out, covered
        group, off, idx = self._groups(X, groups)
        out = np.empty((B, self.n_out))
        covered = np.empty(B, np.bool_)
        kern = bp.predict_serial if B < SERIAL_BELOW else bp.predict_parallel
        kern(X, np.ascontiguousarray(group, np.int64), variant, off, idx, center, inv, hw, fit,
             Wtab, x0, out, covered)
        return out, covered

    def _quad(self) -> np.ndarray:
        """Quadratic-form match coefficients, transposed (F, size), cached until the
        population learns."""
        key = (self.pop.time, self.pop.size)
        if self._quad_cache is None or self._quad_cache[0] != key:
            q = bp.quad_coefficients(self.pop.view('center'), self.pop.view('inv'))
            self._quad_cache = (key, np.ascontiguousarray(q.T))
        return self._quad_cache[1]

    def predict(self, X: np.ndarray, groups: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Fitness-weighted prediction (Eq. 2) of X (B, n) -> (Y_hat (B, m), covered (B,));
        Y_hat = 0 where no classifier matches; groups as for predict_with."""
        X = np.atleast_2d(X)
        return self.predict_with(X, self._wtab(), np.zeros(len(X), np.int64), groups)

    def predict_variants(self, X: np.ndarray, variant: np.ndarray, thetas: np.ndarray,
                         groups: tuple | None = None) -> np.ndarray:
        """State b predicted with theta thetas[variant[b]]: X (B, n), variant (B,) int,
        thetas (K, D) -> Y_hat (B, m) (zeros where nothing matches); groups as for
        predict_with."""
        variant, thetas = self._checked_variants(X, variant, thetas)
        return self.predict_with(X, thetas, variant, groups)[0]

    def _checked_variants(self, X: np.ndarray, variant: np.ndarray, thetas: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray]:
        """(variant (B,) int64, thetas (K, D) contiguous float64); ValueError unless D is
        the population's and every variant is a row of thetas."""
        thetas = np.ascontiguousarray(np.atleast_2d(thetas), dtype=np.float64)
        variant = np.ascontiguousarray(variant, dtype=np.int64)
        if thetas.shape[1] != self.n_theta:
            raise ValueError(f"theta has D = {thetas.shape[1]}, population needs {self.n_theta}")
        if variant.shape != (len(np.atleast_2d(X)),) or (variant.size and (
                variant.min() < 0 or variant.max() >= len(thetas))):
            raise ValueError("variant must be (B,) with values in [0, K)")
        return variant, thetas

    def predict_line(self, X: np.ndarray, variant: np.ndarray, thetas: np.ndarray,
                     scale: np.ndarray, groups: tuple | None = None) -> np.ndarray:
        """A trial line: state b predicted with theta thetas[0] + scale[b] thetas[variant[b]],
        as predict_variants with row 0 plus scale times predict_variants with variant (the
        prediction is linear in the weights), bit for bit; with groups, each state matched
        once. X (B, n), variant (B,), thetas (K, D), scale (B,) -> Y_hat (B, m)."""
        X = np.ascontiguousarray(np.atleast_2d(X), dtype=np.float64)
        scale = np.asarray(scale, np.float64)
        if self.n_in > 2 and groups is not None and len(X) >= SERIAL_BELOW:
            variant, thetas = self._checked_variants(X, variant, thetas)
            if X.shape[1] != self.n_in:
                raise ValueError(f"expected states (B, {self.n_in}), got {X.shape}")
            _, _, _, fit = self._tables()
            group, table = groups
            return sm.predict_sliced_line(X, group, table, fit, thetas, variant, scale,
                                          self.config.prediction_offset, self.n_out)
        return self.predict_variants(X, np.zeros_like(variant), thetas, groups) + \
            scale[:, None] * self.predict_variants(X, variant, thetas, groups)

    # -- theta
    @property
    def n_theta(self) -> int:
        """D = size x (n+1) x m."""
        return self.pop.size * (self.n_in + 1) * self.n_out

    def _wtab(self) -> np.ndarray:
        return self.pop.W[:self.pop.size].reshape(1, -1)

    def get_theta(self) -> np.ndarray:
        """All prediction weights, (D,) classifier-major, then input (bias first), output."""
        return self.pop.W[:self.pop.size].ravel().copy()

    def set_theta(self, theta: np.ndarray) -> None:
        """Replace all prediction weights (conditions, fitness untouched)."""
        theta = np.asarray(theta, dtype=np.float64)
        if theta.shape != (self.n_theta,) or not np.all(np.isfinite(theta)):
            raise ValueError(f"theta must be finite with shape ({self.n_theta},), got {theta.shape}")
        self.pop.W[:self.pop.size] = theta.reshape(self.pop.size, self.n_in + 1, self.n_out)

    def info(self) -> dict:
        p = self.pop
        s = p.size
        return {'n_in': self.n_in, 'n_out': self.n_out, 'size': s, 'micro': p.micro,
                'iterations': p.time, 'D': self.n_theta,
                'mean_error': float(np.average(p.err[:s], weights=p.num[:s])) if s else None,
                'mean_experience': float(np.mean(p.exp[:s])) if s else None,
                'support_points': None if self.support is None else len(self.support.points),
                'support_radius': None if self.support is None else self.support.radius}
