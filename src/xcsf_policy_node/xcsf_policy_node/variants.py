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

    def lookup(self, episode_ids: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(row (A,), theta table, scale) for batch episode ids (A,), the policy's
        actions(states, row, table, scale): row v of an (N, D) table of variants and scale
        None; a trial line: row 1 + trial of an (M+1, D) table (row 0 mu, then each trial's
        direction) and scale (A,) = steps_v. Builds the rows not seen yet in this
        generation; ValueError without a generation or for ids beyond N x M."""
        gen = self.generation
        if gen is None:
            raise ValueError("use_generation is true but no CEPS generation fits the population")
        ids = np.asarray(episode_ids, dtype=np.int64)
        v = gen.variant_of(ids)
        if gen.trial_dirs is None:
            row, scale = v, None
        else:
            row, scale = 1 + ids % gen.M, gen.steps[v]
        if self._tab is None:
            self._tab = np.empty((len(self._filled), gen.D))
            if scale is not None:
                self._tab[0], self._filled[0] = gen.mu, True
        new = np.unique(row[~self._filled[row]])
        if new.size:
            self._tab[new] = gen.thetas(new) if scale is None else \
                np.stack([gen.trial_direction(int(r) - 1) for r in new])
            self._filled[new] = True
        return row, self._tab, scale

    @property
    def built(self) -> int:
        return int(self._filled.sum())
