"""Run selection: validation targets over the demonstrated region, closed-loop scores, and
greedy forward selection of the runs to merge."""
import numpy as np
import pytest

from arm_sim_node.episodes import run_episodes
from arm_sim_node.plant import forward_kinematics
from arm_sim_node.task import LEARNING_MEAN, learning_targets
from xcsf_policy_node.config import XCSFConfig
from xcsf_policy_node.merged_runs import merge
from xcsf_policy_node.policy import XCSFPolicy
from xcsf_policy_node.run_selection import closed_loop_J, greedy_selection, validation_targets
from xcsf_policy_node.xcsf import XCSF


def test_validation_targets_cover_the_disc_of_two_sd():
    xy = learning_targets(0).xy
    q = validation_targets(xy, 300, seed=3)
    assert q.shape == (300, 2) and np.all(q[:, 1] > 0)
    d = np.linalg.norm(forward_kinematics(q) - xy.mean(0), axis=1)
    r = 2 * np.sqrt(xy.var(0).mean())
    assert 0.18 < r < 0.22                       # the learning targets' sd is 0.1 m
    assert d.max() <= r + 1e-9 and d.max() > 0.95 * r
    assert 0.6 < np.mean(d < r / np.sqrt(2)) / 0.5 < 1.4   # uniform: half the area inside r/sqrt(2)
    assert np.linalg.norm(xy.mean(0) - LEARNING_MEAN) < 0.03
    np.testing.assert_array_equal(q, validation_targets(xy, 300, seed=3))
    assert not np.array_equal(q, validation_targets(xy, 300, seed=4))
    with pytest.raises(ValueError, match='two distinct'):
        validation_targets(np.tile(xy[:1], (5, 1)), 10, seed=0)
    with pytest.raises(ValueError, match='too few reachable'):
        validation_targets([[3.0, 3.0], [3.1, 3.0]], 10, seed=0)


@pytest.fixture(scope='module')
def runs():
    """Five small runs of different quality on a 2-D function."""
    rng = np.random.default_rng(1)
    X = rng.uniform(-1, 1, (2000, 2))
    Y = np.sin(3 * X[:, :1]) * X[:, 1:]
    cfg = XCSFConfig(max_size=60)
    return [XCSF(2, 1, cfg).fit(X, Y, iterations=its, rng=s)
            for s, its in zip(range(5), (300, 3000, 1000, 3000, 100))]


def neg_rmse(model):
    X = np.random.default_rng(2).uniform(-1, 1, (2000, 2))
    P, _ = model.predict(X)
    return -float(np.sqrt(np.mean((P[:, 0] - np.sin(3 * X[:, 0]) * X[:, 1]) ** 2)))


def test_greedy_selection_adds_runs_while_the_merge_scores_better(runs):
    seen = []
    sel = greedy_selection(runs, neg_rmse, keep=3, on_score=lambda k, v: seen.append(k))
    singles = {i: sel.scores[(i,)] for i in range(5)}
    assert sel.kept[0] == max(singles, key=singles.get)
    assert len(set(sel.kept)) == len(sel.kept) <= 3
    for n in range(2, len(sel.kept) + 1):        # each addition was the best one and helped
        before, now = tuple(sorted(sel.kept[:n - 1])), tuple(sorted(sel.kept[:n]))
        assert sel.scores[now] > sel.scores[before]
        options = [tuple(sorted(sel.kept[:n - 1] + [i])) for i in range(5) if i not in sel.kept[:n - 1]]
        assert sel.scores[now] == max(sel.scores[o] for o in options)
    if len(sel.kept) < 3:                        # it stopped: no addition helped
        rest = [tuple(sorted(sel.kept + [i])) for i in range(5) if i not in sel.kept]
        assert all(sel.scores[o] <= sel.score for o in rest)
    assert sel.score == pytest.approx(neg_rmse(merge([runs[i] for i in sorted(sel.kept)])))
    assert len(seen) == len(sel.scores) and set(seen) == set(sel.scores)
    assert greedy_selection(runs, neg_rmse, keep=1).kept == [sel.kept[0]]
    top2 = sorted(singles, key=lambda i: -singles[i])[:2]
    two = greedy_selection(runs, neg_rmse, keep=3, finalists=2)   # merges of the 2 best only
    assert set(two.kept) <= set(top2) and two.kept[0] == top2[0]
    assert set(two.scores) <= {(i,) for i in range(5)} | {tuple(sorted(top2))}
    with pytest.raises(ValueError):
        greedy_selection([], neg_rmse, keep=1)
    with pytest.raises(ValueError):
        greedy_selection(runs, neg_rmse, keep=1, finalists=0)


def test_closed_loop_J_is_the_mean_J_of_the_policy_episodes():
    xy = np.array([[0.0, 0.45], [0.1, 0.4]])
    q = validation_targets(xy, 3, seed=0)
    rng = np.random.default_rng(0)
    X, Y = rng.uniform(-1, 1, (500, 6)), rng.uniform(0.0, 0.3, (500, 6))
    m = XCSF(6, 6, XCSFConfig(max_size=50)).fit(X, Y, iterations=500, rng=0)
    J = closed_loop_J(m, q, draws=2, seed=5, noise_std=0.02)
    ref = run_episodes(XCSFPolicy(m), np.tile(q, (2, 1)), seed=5, noise_std=0.02).J.mean()
    assert J == ref and np.isfinite(J)
    assert closed_loop_J(m, q, draws=2, seed=6, noise_std=0.02) != J
