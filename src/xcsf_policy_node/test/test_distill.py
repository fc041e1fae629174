"""Distillation of per-target steps (xcsf_policy_node.distill): the CG solution is the
least-squares one (weighted when rows are weighted), and a trial that asks to keep its
outputs is kept."""
from __future__ import annotations

import numpy as np
import pytest

from arm_sim_node.plant import DEFAULT
from xcsf_policy_node import population_file
from xcsf_policy_node.distill import distill
from xcsf_policy_node.match_sets import match_sets
from xcsf_policy_node.policy import normalise_states
from tests.support import tiny_population


@pytest.fixture(scope='module')
def model(tmp_path_factory):
    return population_file.load(tiny_population(tmp_path_factory.mktemp('pop') / 'tiny.npz'))


def states(rng, n, target):
    lo, hi = np.asarray(DEFAULT.q_min), np.asarray(DEFAULT.q_max)
    x = np.column_stack([rng.uniform(lo, hi, (n, 2)), rng.uniform(-1, 1, (n, 2))])
    return np.column_stack([np.tile(target, (n, 1)), x])


def design(model, S):
    """Dense Phi (R, size (n+1)): u_o(s) = Phi(s) theta[:, :, o]."""
    Z = normalise_states(S)
    moff, mcls, ma = match_sets(model, Z)
    Xt = np.column_stack([np.full(len(Z), model.config.prediction_offset), Z])
    n1 = Xt.shape[1]
    P = np.zeros((len(Z), model.pop.size * n1))
    for r in range(len(Z)):
        for k in range(moff[r], moff[r + 1]):
            P[r, mcls[k] * n1:(mcls[k] + 1) * n1] += ma[k] * Xt[r]
    return P


@pytest.mark.parametrize('weighted', [False, True])
def test_distill_is_the_least_squares_step(model, weighted):
    rng = np.random.default_rng(3)
    size, n1, m = model.pop.size, 7, 6
    S = np.concatenate([states(rng, 60, [0.3, 1.2]), states(rng, 50, [-0.2, 1.8])])
    trial = np.r_[np.zeros(60, int), np.ones(50, int)]
    cls = [np.sort(rng.choice(size, 12, replace=False)), np.sort(rng.choice(size, 9,
                                                                            replace=False))]
    val = rng.standard_normal((21, n1, m))
    dirs = (np.array([0, 12, 21]), np.concatenate(cls), val)
    scale = np.array([0.5, 2.0])
    lam = 1e-3
    w = np.where(trial == 1, 10.0, 1.0) if weighted else None
    delta, info = distill(model, S, trial, dirs, scale, lam=lam, iterations=400, weight=w)
    P = design(model, S)
    dense = np.zeros((2, size, n1, m))
    for j in range(2):
        dense[j][dirs[1][dirs[0][j]:dirs[0][j + 1]]] = scale[j] * val[dirs[0][j]:dirs[0][j + 1]]
    Y = np.concatenate([P[trial == j] @ dense[j].reshape(size * n1, m) for j in range(2)])
    sw = np.sqrt(w)[:, None] if weighted else 1.0       # weighted rows: sqrt(w) Phi, sqrt(w) y
    P, Y = sw * P, sw * Y
    ref = np.linalg.solve(P.T @ P + lam * np.eye(size * n1), P.T @ Y)   # (size n1, m)
    got = delta.reshape(size, n1, m).reshape(size * n1, m)
    assert np.linalg.norm(got - ref) <= 1e-6 * np.linalg.norm(ref)
    assert info['rows'] == 110 and info['residual'] < 1e-6
    assert info['misfit'] == pytest.approx(np.linalg.norm(P @ ref - Y) / np.linalg.norm(Y),
                                           rel=1e-6)
    if weighted:
        with pytest.raises(ValueError, match='weight'):
            distill(model, S, trial, dirs, scale, weight=np.zeros(len(S)))


def test_a_trial_with_scale_zero_is_kept(model):
    """Only trial 0 moves; trial 1's rows (scale 0) ask for no change where it goes."""
    rng = np.random.default_rng(4)
    size = model.pop.size
    S = np.concatenate([states(rng, 80, [0.3, 1.2]), states(rng, 80, [0.3, 1.2])])
    trial = np.r_[np.zeros(80, int), np.ones(80, int)]
    dirs = (np.array([0, size, 2 * size]), np.r_[np.arange(size), np.arange(size)],
            np.ones((2 * size, 7, 6)))
    alone, _ = distill(model, S[:80], trial[:80], dirs, np.array([1.0, 0.0]))
    both, _ = distill(model, S, trial, dirs, np.array([1.0, 0.0]))
    P = design(model, S)
    moved = lambda d: np.linalg.norm(P[80:] @ d.reshape(size * 7, 6))
    assert moved(both) < 0.6 * moved(alone)      # the kept trial holds its outputs
    heavy, _ = distill(model, S, trial, dirs, np.array([1.0, 0.0]),
                       weight=np.where(trial == 1, 20.0, 1.0))
    assert moved(heavy) < 0.5 * moved(both)      # weighed more, it holds them closer
    none, info = distill(model, S, trial, dirs, np.zeros(2))
    assert not none.any() and info['misfit'] == 0.0
    with pytest.raises(ValueError, match='scale per trial'):
        distill(model, S, trial, dirs, np.zeros(3))
