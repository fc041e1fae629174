"""The XCSF policy: state normalisation (DESIGN.md 4.12) and the policy callable of
arm_sim_node.episodes.run_episodes.

Policy state s = (q*, q, qdot) (B, 6) [rad, rad/s]; the XCSF input is
z = (2 (q* - q_min) / (q_max - q_min) - 1, same for q, qdot / 100) in [-1, 1]^6; the output
is the 6 muscle activations, clipped to [0, 1] (zeros where nothing matches: the default
action of the paper, and where the population's `support`, if it has one, says the state is
farther than its radius from every training input: support.py).
"""
from __future__ import annotations

from functools import lru_cache
from typing import Callable

import numpy as np

from arm_sim_node.plant import DEFAULT, ArmParams

from .support import extend
from .xcsf import XCSF

VELOCITY_BOUND = 100.0
"""Velocities are normalised by [-100, 100] rad/s."""


@lru_cache(maxsize=8)
def _joint_box(params: ArmParams) -> tuple[np.ndarray, np.ndarray]:
    """(q_min, q_max - q_min) for (q*, q), each (4,)."""
    lo, hi = np.asarray(params.q_min), np.asarray(params.q_max)
    return np.tile(lo, 2), np.tile(hi - lo, 2)


def normalise_states(S: np.ndarray, params: ArmParams = DEFAULT) -> np.ndarray:
    """(B, 6) policy states -> (B, 6) XCSF inputs in [-1, 1] (velocities beyond the bound
    map outside)."""
    S = np.atleast_2d(np.asarray(S, dtype=np.float64))
    if S.shape[1] != 6:
        raise ValueError(f"policy states must be (B, 6), got {S.shape}")
    lo, width = _joint_box(params)
    Z = np.empty_like(S)
    Z[:, 0:4] = 2.0 * (S[:, 0:4] - lo) / width - 1.0
    Z[:, 4:6] = S[:, 4:6] / VELOCITY_BOUND
    return Z


class XCSFPolicy:
    """policy(states (A, 6), episode_indices (A,)) -> activations (A, 6) in [0, 1].

    thetas (K, D) with variant_of(episode_indices) -> (A,) rows: per-episode theta variants
    (CEPS); without them the population's own weights. Matching is pruned per target q*
    (constant during an episode): the match data of each distinct target
    (XCSF.candidates, and Support.candidates if model.support is set) is computed once,
    when the target is first seen."""

    def __init__(self, model: XCSF, thetas: np.ndarray | None = None,
                 variant_of: Callable[[np.ndarray], np.ndarray] | None = None,
                 params: ArmParams = DEFAULT):
        if (thetas is None) != (variant_of is None):
            raise ValueError("give both thetas and variant_of, or neither")
        self.model, self.params, self.variant_of = model, params, variant_of
        self.thetas = None if thetas is None else np.ascontiguousarray(np.atleast_2d(thetas))
        if self.thetas is not None and self.thetas.shape[1] != model.n_theta:
            raise ValueError(f"thetas have D = {self.thetas.shape[1]}, model {model.n_theta}")
        self._model_key = None
        self._group_ids: dict[bytes, int] = {}
        self._cand: tuple | None = None
        self._support, self._sup = None, None   # the support the tables were built for

    def _groups(self, Z: np.ndarray) -> tuple:
        """(group (A,), *match data) over the distinct targets in Z[:, :2]; everything is
        recomputed after the population has learned."""
        key = (self.model.pop.time, self.model.pop.size)
        if key != self._model_key or self.model.support is not self._support:
            self._model_key, self._group_ids, self._cand = key, {}, None
            self._support, self._sup = self.model.support, None
        T = Z[:, :2]
        if len(T) and (T == T[0]).all():  # one target (a single episode): no sort
            G, inv = T[:1].copy(), np.zeros(len(T), np.int64)
        else:   # rows as complex numbers: the same lexicographic unique, ~7x faster
            v, inv = np.unique(np.ascontiguousarray(T).view(np.complex128).ravel(),
                               return_inverse=True)
            G = v.view(np.float64).reshape(-1, 2)
        keys = [g.tobytes() for g in G]
        new = [k for k in keys if k not in self._group_ids]
        if new:
            for k in new:
                self._group_ids[k] = len(self._group_ids)
            newG = np.array([np.frombuffer(k) for k in new])
            if self.model.n_in > 2 and self._cand is not None:   # slice tables extend
                self._cand = (self._cand[0].extend(self.model.candidates(newG)[0]),)
            else:
                allG = np.array([np.frombuffer(k) for k in self._group_ids])
                self._cand = self.model.candidates(allG)
            sup = self.model.support
            if sup is not None:
                more = sup.candidates(newG)
                self._sup = more if self._sup is None else extend(*self._sup, more)
        ids = np.array([self._group_ids[k] for k in keys], np.int64)
        return (ids[inv.ravel()], *self._cand)

    def actions(self, states: np.ndarray, variant: np.ndarray | None = None,
                thetas: np.ndarray | None = None, scale: np.ndarray | None = None
                ) -> np.ndarray:
        """Activations (A, 6) for policy states (A, 6); variant (A,) rows of thetas (K, D)
        (default: the thetas given at construction), none: the population's own weights.
        With scale (A,): the weights of row a are thetas[0] + scale_a thetas[variant_a] (a
        trial line, variants.VariantTable.lookup)."""
        Z = normalise_states(states, self.params)
        groups = self._groups(Z)
        if variant is None:
            Y, _ = self.model.predict(Z, groups)
        else:
            tab = self.thetas if thetas is None else thetas
            Y = self.model.predict_variants(Z, variant, tab, groups) if scale is None else \
                self.model.predict_line(Z, variant, tab, scale, groups)
        if self.model.support is not None:
            inside = self.model.support.inside(Z, (groups[0], *self._sup))
            if not inside.all():
                Y[~inside] = 0.0
        return np.clip(Y, 0.0, 1.0)

    def __call__(self, states: np.ndarray, episode_indices: np.ndarray) -> np.ndarray:
        v = None if self.variant_of is None else self.variant_of(np.asarray(episode_indices))
        return self.actions(states, v)
