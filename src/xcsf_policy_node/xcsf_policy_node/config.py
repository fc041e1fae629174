"""Hyperparameters of XCSF in one typed dataclass (JavaXCSF's defaults; `paper()` preset).

Inputs live in the box [input_low, input_high]^n (DESIGN.md 4.12: [-1, 1]). JavaXCSF's
stretches are given for inputs in [0, 1]; here they are scaled by the box width, so the
same numbers mean the same relative sizes.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

import numpy as np


@dataclass(frozen=True)
class XCSFConfig:
    """XCSF for function approximation (Wilson 2002; Butz, Lanzi, Wilson 2008; JavaXCSF)."""

    max_size: int = 6400
    """N, maximum population size in micro-classifiers (sum of numerosities)."""
    iterations: int = 100_000
    """Learning iterations (one random training sample each)."""
    epsilon0: float = 0.01
    """Target error: a classifier with error below it is fully accurate. The error is
    JavaXCSF's: sum over the outputs of |y - y_hat| (after the RLS step)."""
    beta: float = 0.1
    """Learning rate of error, fitness and match-set-size estimates."""
    alpha: float = 1.0
    """Accuracy fall-off factor: kappa = alpha (eps / eps0)^-nu above eps0."""
    nu: float = 5.0
    """Accuracy exponent."""
    delta: float = 0.1
    """Deletion: fitness below delta x mean fitness raises the deletion vote."""
    theta_ga: float = 50.0
    """GA threshold: the GA runs in the match set when its mean time since the last GA exceeds it."""
    tournament: float = 0.4
    """Tournament selection: fraction of the match set's micro-classifiers in each tournament."""
    p_mutation: float = 1.0
    """Mutation: expected mutated alleles per condition (probability p_mutation / n_alleles each)."""
    p_crossover: float = 1.0
    """Probability of uniform crossover between the two offspring."""
    theta_del: int = 20
    """Experience above which a low fitness raises the deletion vote."""
    theta_sub: int = 20
    """Experience above which an accurate classifier may subsume."""
    ga_subsumption: bool = True
    """A parent that is accurate, experienced and contains the offspring absorbs it."""
    init_error: float = 0.0
    """Prediction error of a covering classifier."""
    init_fitness: float = 0.01
    """Fitness of a covering classifier."""
    offspring_error_reduction: float = 1.0
    """Offspring error = this x mean parent error."""
    offspring_fitness_reduction: float = 0.1
    """Offspring fitness = this x mean parent micro-fitness."""
    min_stretch: float = 0.01
    """Smallest stretch (semi-axis) of a condition, relative to the unit input range."""
    cover_range: float = 0.99
    """Covering stretch: min_stretch + U(0, 1) x cover_range, relative to the unit input range."""
    rls_init_scale: float = 1000.0
    """RLS gain matrix at creation: rls_init_scale x I."""
    rls_lambda: float = 1.0
    """RLS forgetting factor (1: no forgetting)."""
    prediction_offset: float = 1.0
    """Constant bias input x0 of the linear predictions."""
    compaction: bool = False
    """JavaXCSF's condensation/compaction phase; not implemented, must stay False."""
    input_low: float = -1.0
    """Lower bound of every input (condition centres are kept inside the box)."""
    input_high: float = 1.0
    """Upper bound of every input."""

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        pos = ('epsilon0', 'alpha', 'nu', 'rls_init_scale', 'min_stretch')
        for k in pos:
            if not (np.isfinite(getattr(self, k)) and getattr(self, k) > 0):
                raise ValueError(f"{k} must be finite and > 0, got {getattr(self, k)}")
        if self.max_size < 1 or self.iterations < 0:
            raise ValueError("max_size must be >= 1 and iterations >= 0")
        for k in ('beta', 'tournament', 'p_crossover', 'delta'):
            if not 0 < getattr(self, k) <= 1:
                raise ValueError(f"{k} must be in (0, 1], got {getattr(self, k)}")
        if not 0 < self.rls_lambda <= 1:
            raise ValueError(f"rls_lambda must be in (0, 1], got {self.rls_lambda}")
        if not (0 <= self.p_mutation <= 1 and self.cover_range >= 0 and self.theta_ga >= 0):
            raise ValueError("p_mutation in [0, 1], cover_range >= 0, theta_ga >= 0 required")
        if self.init_fitness <= 0 or self.init_error < 0:
            raise ValueError("init_fitness must be > 0 and init_error >= 0")
        if not self.input_high > self.input_low:
            raise ValueError("input_high must exceed input_low")
        if self.compaction:
            raise ValueError("compaction is not implemented (the paper disables it)")

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> 'XCSFConfig':
        """Build from a dict (unknown keys -> ValueError); values are cast to the field type."""
        names = {f.name: f for f in fields(cls)}
        bad = set(d) - set(names)
        if bad:
            raise ValueError(f"unknown XCSF config keys: {sorted(bad)}")
        kw = {}
        for k, v in d.items():
            t = names[k].type
            kw[k] = bool(v) if t in ('bool', bool) else int(v) if t in ('int', int) else float(v)
        return cls(**kw)

    def replace(self, **kw) -> 'XCSFConfig':
        return replace(self, **kw)

    def hp_vector(self) -> np.ndarray:
        """The numeric fields in HP order, for the numba kernels."""
        return np.array([float(getattr(self, k)) for k in HP], dtype=np.float64)


def paper() -> XCSFConfig:
    """Section 3.3: 100,000 iterations, N = 6,400, beta = 1.0, compaction off."""
    return XCSFConfig(max_size=6400, iterations=100_000, beta=1.0, compaction=False)


HP = ('max_size', 'epsilon0', 'beta', 'alpha', 'nu', 'delta', 'theta_ga', 'tournament',
      'p_mutation', 'p_crossover', 'theta_del', 'theta_sub', 'ga_subsumption', 'init_error',
      'init_fitness', 'offspring_error_reduction', 'offspring_fitness_reduction', 'min_stretch',
      'cover_range', 'rls_init_scale', 'rls_lambda', 'prediction_offset', 'input_low',
      'input_high')
"""Order of XCSFConfig.hp_vector(); the kernels index it with the H_* constants below."""
(H_N, H_EPS0, H_BETA, H_ALPHA, H_NU, H_DELTA, H_THGA, H_TOUR, H_PMUT, H_PX, H_THDEL, H_THSUB,
 H_GASUB, H_ERR0, H_FIT0, H_ERRRED, H_FITRED, H_SMIN, H_SCOV, H_RLS0, H_LAMBDA, H_X0, H_LO,
 H_HI) = range(len(HP))
