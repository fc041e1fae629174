"""Variant policies for the evaluator (ROS-free): state b acts with parameter vector thetas[v[b]].

`LinearPolicy` is a small real policy (for tests and the optimiser comparison when no
XCSF population is at hand); `XCSFVariantPolicy` wraps an XCSF population of
xcsf_policy_node (its theta = all prediction weights).
"""
from __future__ import annotations

import numpy as np
from arm_sim_node.plant import DEFAULT

_Q_LO, _Q_HI = np.asarray(DEFAULT.q_min, float), np.asarray(DEFAULT.q_max, float)


def normalise_state(s: np.ndarray) -> np.ndarray:
    """Policy states (A, 6) = (q*, q, qdot) -> [-1, 1] by the joint box and +-100 rad/s."""
    lo = np.concatenate([_Q_LO, _Q_LO, [-100.0, -100.0]])
    hi = np.concatenate([_Q_HI, _Q_HI, [100.0, 100.0]])
    return 2.0 * (np.asarray(s, dtype=np.float64) - lo) / (hi - lo) - 1.0


class LinearPolicy:
    """u = clip([z, 1] W, 0, 1) with z the normalised state and W (7, 6) = theta.reshape(7, 6)."""

    dim = 42

    def __call__(self, states: np.ndarray, variants: np.ndarray, thetas: np.ndarray
                 ) -> np.ndarray:
        z = np.concatenate([normalise_state(states), np.ones((len(states), 1))], 1)
        W = np.asarray(thetas, dtype=np.float64).reshape(-1, 7, 6)
        return np.clip(np.einsum('ak,akm->am', z, W[variants]), 0.0, 1.0)


class XCSFVariantPolicy:
    """Variant policy of an XCSF population (xcsf_policy_node): theta = its prediction weights.

    Wraps xcsf_policy_node.policy.XCSFPolicy (input normalisation, per-target candidate
    lists, outputs clipped to [0, 1]); `thetas` (K, D) are handed over per call."""

    def __init__(self, model):
        from xcsf_policy_node.policy import XCSFPolicy
        self.model = model
        self.dim = int(model.n_theta)
        self._policy = XCSFPolicy(model)

    def __call__(self, states: np.ndarray, variants: np.ndarray, thetas: np.ndarray,
                 scale: np.ndarray | None = None) -> np.ndarray:
        """scale (A,): row a plays thetas[0] + scale_a thetas[variants_a] (a trial line)."""
        return self._policy.actions(states, np.asarray(variants, dtype=np.int64),
                                    np.ascontiguousarray(thetas, dtype=np.float64), scale)


def load_population(path: str):
    """(model, theta0 (D,)) of an XCSF population file; FileNotFoundError / ValueError."""
    from xcsf_policy_node import population_file
    model = population_file.load(path)
    return model, model.get_theta()


def save_population(model, theta: np.ndarray, path: str) -> str:
    """Write the population with its prediction weights replaced by theta; returns the path."""
    from xcsf_policy_node import population_file
    model.set_theta(np.asarray(theta, dtype=np.float64))
    return str(population_file.save(model, path))
