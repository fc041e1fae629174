"""CEPS variant thetas of a population, rebuilt once per generation (ROS-free).

A generation (arm_sim_node.generation.Generation) carries mu, sigma and N seeds; the batch
episode e is played by variant v = e // M with theta_v = mu + sigma eps(seed_v). Only the
variants that appear are built, once per generation, into an (N, D) table whose row v is
theta_v (rows never touched cost no memory). A trial line generation (one direction per
trial) builds row 0 = mu and row 1 + j = trial j's direction instead: episode e of variant
v = e // M and trial j = e % M plays mu + steps_v dir_j, which the policy computes as
prediction(mu) + steps_v prediction(dir_j) (the prediction is linear in the weights)."""
from __future__ import annotations

import numpy as np

from arm_sim_node.generation import Generation

from .xcsf import XCSF


class VariantTable:
    def __init__(self):
        self.model: XCSF | None = None
        self.generation: Generation | None = None
        """The generation in use (accepted for the current model)."""
        self.pending: Generation | None = None
        """The last generation received (applied when a population is installed)."""
        self._tab: np.ndarray | None = None
        self._filled = np.zeros(0, bool)

    def set_model(self, model: XCSF) -> None:
        self.model, self.generation, self._tab = model, None, None

    def set_generation(self, gen: Generation) -> str | None:
        """Use gen; returns the reason if it does not fit the model (then nothing changes)."""
        if self.model is None:
            return "no population loaded"
        if gen.D != self.model.n_theta:
            return (f"its D = {gen.D} differs from the population's D = {self.model.n_theta} "
                    f"({self.model.pop.size} classifiers x 7 x 6)")
        self.generation, self._tab = gen, None
        self._filled = np.zeros(gen.N if gen.trial_dirs is None else gen.M + 1, bool)
        return None

    def lookup_line(self, episode_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Trial line generation: (scale (A,) = steps_v, row (A,) = 1 + trial, table (M+1, D)
        with row 0 mu) for batch episode ids (A,)."""
        gen = self.generation
        ids = np.asarray(episode_ids, dtype=np.int64)
        v, j = gen.variant_of(ids), ids % gen.M
        if self._tab is None:
            self._tab = np.empty((gen.M + 1, gen.D))
            self._tab[0] = gen.mu
            self._filled[0] = True
        for t in np.unique(j[~self._filled[1 + j]]):
            self._tab[1 + t] = gen.trial_direction(int(t))
            self._filled[1 + t] = True
        return gen.steps[v], 1 + j, self._tab

    def lookup(self, episode_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(variant (A,), theta table (N, D)) for batch episode ids (A,); builds the thetas of
        variants not seen yet in this generation. ValueError without a generation or for ids
        beyond N x M."""
        gen = self.generation
        if gen is None:
            raise ValueError("use_generation is true but no CEPS generation fits the population")
        v = gen.variant_of(np.asarray(episode_ids, dtype=np.int64))
        new = np.unique(v[~self._filled[v]])
        if new.size:
            if self._tab is None:
                self._tab = np.empty((gen.N, gen.D))
            self._tab[new] = gen.thetas(new)
            self._filled[new] = True
        return v, self._tab

    @property
    def built(self) -> int:
        return int(self._filled.sum())
