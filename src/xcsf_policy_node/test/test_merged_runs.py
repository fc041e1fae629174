"""Merged XCSF runs: the union population predicts the fitness-weighted mean of the runs'
predictions, and learning several runs in threads gives the same population as one by one."""
import numpy as np
import pytest

from xcsf_policy_node.conditions import MATCH_ACTIVITY, activity
from xcsf_policy_node.config import XCSFConfig
from xcsf_policy_node.merged_runs import fit_runs, merge
from xcsf_policy_node.xcsf import XCSF

CFG = XCSFConfig(max_size=120)


@pytest.fixture(scope='module')
def data():
    rng = np.random.default_rng(5)
    X = rng.uniform(-1, 1, (3000, 3))
    Y = np.stack([np.sin(2 * X[:, 0]) * X[:, 1], 0.5 + 0.3 * np.cos(2 * X[:, 2])], 1)
    return X, Y


@pytest.fixture(scope='module')
def runs(data):
    X, Y = data
    return [XCSF(3, 2, CFG).fit(X, Y, iterations=4000, rng=s) for s in (3, 4, 5)]


def matched_fitness(m, X):
    p = m.pop
    return ((activity(X, p.view('center'), p.view('inv')) > MATCH_ACTIVITY) * p.view('fit')).sum(1)


def test_merged_prediction_is_the_fitness_weighted_mean(runs):
    X = np.random.default_rng(6).uniform(-1.1, 1.1, (500, 3))
    merged = merge(runs)
    assert merged.pop.size == sum(m.pop.size for m in runs)
    assert merged.pop.micro == sum(m.pop.micro for m in runs) == merged.config.max_size
    Y, cov = merged.predict(X)
    F = np.stack([matched_fitness(m, X) for m in runs])              # (R, B)
    P = np.stack([m.predict(X)[0] for m in runs])                    # (R, B, m)
    expect = np.einsum('rb,rbm->bm', F, P) / np.maximum(F.sum(0), 1e-300)[:, None]
    np.testing.assert_array_equal(cov, F.sum(0) > 0)
    assert cov.mean() > 0.9
    np.testing.assert_allclose(Y[cov], expect[cov], atol=1e-10)
    assert merged.n_theta == sum(m.n_theta for m in runs)


def test_runs_in_threads_equal_runs_one_by_one(data, runs):
    X, Y = data
    seen = []
    cfg = CFG.replace(iterations=4000)
    m = fit_runs(X, Y, cfg, [3, 4, 5], callback=lambda r, p: seen.append((r, p.iteration)),
                 report_every=2000, threads=2)
    ref = merge(runs)
    for f in ('center', 'inv', 'W', 'fit', 'num'):
        np.testing.assert_array_equal(m.pop.view(f), ref.pop.view(f))
    assert sorted(seen) == [(r, i) for r in range(3) for i in (2000, 4000)]
    one = fit_runs(X, Y, cfg, [3])                                   # one run: no merge
    np.testing.assert_array_equal(one.pop.view('W'), runs[0].pop.view('W'))
    assert one.config.max_size == CFG.max_size


def test_merge_refuses_what_does_not_fit(runs):
    with pytest.raises(ValueError, match='nothing'):
        merge([])
    with pytest.raises(ValueError, match='3 -> 2'):
        merge([runs[0], XCSF(2, 2, CFG)])
    with pytest.raises(ValueError, match='hyperparameters'):
        merge([runs[0], XCSF(3, 2, CFG.replace(beta=0.5))])
