"""XCSF keeps learning (DAgger, issue 19): the same population continued on new data.

XCSF is an online learner: `continued` copies a population and runs more learning
iterations on (X, Y), typically the aggregate of the demonstrations and the states QOPS
labelled since (qops_node.labels). Classifiers already accurate where the demonstrations
were stay; covering and the GA fill in where the policy went and the demonstrations did not.
A population with a demonstration support (support.py) gets the support of the aggregate's
inputs, same radius.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from .population import Population
from .support import Support
from .xcsf import XCSF, Progress


def copy_model(model: XCSF) -> XCSF:
    """An independent copy of model (population and support)."""
    out = XCSF(model.n_in, model.n_out, model.config)
    out.pop = Population.from_state(model.pop.state_dict(), model.config.max_size)
    out.support = model.support
    return out


def continued(model: XCSF, X: np.ndarray, Y: np.ndarray, iterations: int,
              seed: int | np.random.Generator, callback: Callable[[Progress], None] | None = None,
              report_every: int = 5000) -> XCSF:
    """A copy of model that learned `iterations` more iterations on X (S, n) normalised
    inputs, Y (S, m) targets (model itself is unchanged)."""
    if int(iterations) < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    out = copy_model(model)
    out.fit(X, Y, iterations=int(iterations), rng=seed, callback=callback,
            report_every=report_every)
    if model.support is not None:
        out.support = Support(X, model.support.radius, model.support.lead)
    return out
