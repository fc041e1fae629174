"""Independent XCSF runs merged into one population.

The union of R populations learned from the same data with different seeds is itself an
XCSF population: its prediction (Eq. 2) at x is the fitness-weighted mean over the
classifiers of every run that match x, i.e. the runs' predictions averaged with weights
F_r(x), the fitness each run's match set carries there; merging averages out part of the
variance of a single run's policy across seeds. The runs learn in parallel threads (the learning
loop releases the GIL).
"""
from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, Sequence

import numpy as np

from .config import XCSFConfig
from .population import FLOAT_FIELDS, INT_FIELDS, Population
from .support import Support
from .xcsf import XCSF, Progress


def merge(models: Sequence[XCSF]) -> XCSF:
    """One XCSF whose population is the union of the models' (same inputs, outputs and
    hyperparameters but max_size: the sum of their numerosities) and whose support is the
    union of theirs (all or none, same radius); one model: itself."""
    if not models:
        raise ValueError("nothing to merge")
    first = models[0]
    if len(models) == 1:
        return first
    for m in models[1:]:
        if (m.n_in, m.n_out) != (first.n_in, first.n_out):
            raise ValueError(f"cannot merge populations of {m.n_in} -> {m.n_out} and "
                             f"{first.n_in} -> {first.n_out}")
        if m.config.replace(max_size=first.config.max_size) != first.config:
            raise ValueError("cannot merge populations learned with other hyperparameters")
    sups = [m.support for m in models]
    if any(s is not None for s in sups) and (
            any(s is None for s in sups) or len({s.radius for s in sups}) > 1):
        raise ValueError("cannot merge populations with and without supports, or with "
                         "supports of other radii")
    states = [m.pop.state_dict() for m in models]
    d = {f: np.concatenate([s[f] for s in states]) for f in FLOAT_FIELDS + INT_FIELDS}
    micro = sum(m.pop.micro for m in models)
    d['meta'] = np.array([sum(m.pop.size for m in models), micro,
                          max(m.pop.time for m in models)], np.int64)
    out = XCSF(first.n_in, first.n_out, first.config.replace(max_size=max(micro, 1)))
    out.pop = Population.from_state(d, out.config.max_size)
    if sups[0] is not None:
        out.support = Support(np.concatenate([s.points for s in sups]), sups[0].radius,
                              sups[0].lead)
    return out


def fit_models(X: np.ndarray, Y: np.ndarray, config: XCSFConfig, seeds: Sequence[int],
               callback: Callable[[int, Progress], None] | None = None,
               report_every: int = 1000, threads: int = 2) -> list[XCSF]:
    """Learn one XCSF per seed on (X (S, n), Y (S, m)), in threads; returned in seed order,
    so the result does not depend on the threads. callback(run index, Progress) is called
    under a lock, from the learning threads."""
    X = np.ascontiguousarray(X, dtype=np.float64)
    Y = np.ascontiguousarray(Y, dtype=np.float64)
    lock = threading.Lock()

    def one(r: int) -> XCSF:
        def report(p: Progress) -> None:
            with lock:
                callback(r, p)
        return XCSF(X.shape[1], Y.shape[1], config).fit(
            X, Y, rng=int(seeds[r]), callback=None if callback is None else report,
            report_every=report_every)

    if len(seeds) == 1:
        return [one(0)]
    with ThreadPoolExecutor(max(1, min(threads, len(seeds)))) as pool:
        return list(pool.map(one, range(len(seeds))))


def fit_runs(X: np.ndarray, Y: np.ndarray, config: XCSFConfig, seeds: Sequence[int],
             callback: Callable[[int, Progress], None] | None = None,
             report_every: int = 1000, threads: int = 2) -> XCSF:
    """fit_models merged (one seed: that run itself)."""
    return merge(fit_models(X, Y, config, seeds, callback, report_every, threads))
