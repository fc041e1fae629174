"""Demonstration support: the inside test against brute force, the policy's gate, files,
merges, and the radius chosen by a closed-loop score."""
import numpy as np
import pytest

from arm_sim_node.plant import DEFAULT
from xcsf_policy_node import population_file
from xcsf_policy_node.config import XCSFConfig
from xcsf_policy_node.merged_runs import merge
from xcsf_policy_node.policy import XCSFPolicy, normalise_states
from xcsf_policy_node.run_selection import choose_support, workspace_targets
from xcsf_policy_node.support import Support
from xcsf_policy_node.xcsf import XCSF


def brute_inside(Z, P, r):
    return (np.linalg.norm(Z[:, None] - P[None], axis=2) < r).any(1)


@pytest.fixture(scope='module')
def demo():
    """Policy states of 20 'demonstrations' (20 targets, 40 states each) and a small
    population learned on them."""
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(DEFAULT.q_min), np.asarray(DEFAULT.q_max)
    tq = rng.uniform(lo + 1.0, hi - 1.0, (20, 2))
    S = np.concatenate([np.c_[np.tile(t, (40, 1)), t + rng.normal(0, 0.3, (40, 2)),
                              rng.normal(0, 2, (40, 2))] for t in tq])
    S[:, 2:4] = np.clip(S[:, 2:4], lo, hi)
    Z = normalise_states(S)
    m = XCSF(6, 6, XCSFConfig(max_size=200)).fit(Z, rng.uniform(0.1, 0.5, (len(Z), 6)),
                                                  iterations=3000, rng=0)
    return S, Z, m


@pytest.mark.parametrize('r', [0.05, 0.2, 0.6])
def test_inside_is_some_training_input_within_the_radius(demo, r):
    _, Z, _ = demo
    rng = np.random.default_rng(1)
    Q = np.concatenate([Z[rng.choice(len(Z), 300)] + rng.normal(0, 0.1, (300, 6)),
                        rng.uniform(-1, 1, (300, 6))])
    Q[:100, :2] = Z[rng.choice(len(Z), 100), :2]          # states of demonstrated targets
    sup = Support(Z, r)
    ref = brute_inside(Q, Z, r)
    assert 0 < ref.mean() < 1
    np.testing.assert_array_equal(sup.inside(Q), ref)
    G, inv = np.unique(Q[:, :2], axis=0, return_inverse=True)   # explicit groups, serial
    off, idx = sup.candidates(G)
    np.testing.assert_array_equal(sup.inside(Q, (inv.ravel(), off, idx)), ref)
    for i in range(0, len(Q), 97):
        np.testing.assert_array_equal(sup.inside(Q[i:i + 1]), ref[i:i + 1])
    for e in range(0, len(G), 50):                            # candidates: near, nearest first
        d = np.linalg.norm(sup.points[idx[off[e]:off[e + 1]], :2] - G[e], axis=1)
        assert np.all(d < r) and np.all(np.diff(d) >= 0)
        assert off[e + 1] - off[e] == np.sum(np.linalg.norm(sup.points[:, :2] - G[e], axis=1) < r)


def test_bad_supports_are_refused(demo):
    _, Z, _ = demo
    for pts, r in ((Z[:0], 0.2), (np.full((3, 6), np.nan), 0.2), (Z[:, 0], 0.2),
                   (Z, 0.0), (Z, -1.0), (Z, np.inf)):
        with pytest.raises(ValueError, match='support'):
            Support(pts, r)
    with pytest.raises(ValueError, match='states'):
        Support(Z, 0.2).inside(Z[:, :5])
    with pytest.raises(ValueError, match='leading'):
        Support(Z, 0.2).candidates(Z[:3, :3])


def test_policy_acts_only_inside_its_support(demo):
    S, Z, m = demo
    rng = np.random.default_rng(2)
    far = S[rng.choice(len(S), 200)].copy()
    far[:100, 2:4] += rng.normal(0, 0.5, (100, 2))           # same targets, other postures
    far[100:, 0:2] = rng.uniform(DEFAULT.q_min, DEFAULT.q_max, (100, 2))   # other targets
    states = np.concatenate([S[::7], far])
    free = XCSFPolicy(m).actions(states)
    m.support = Support(Z, 0.15)
    try:
        pol = XCSFPolicy(m)
        gated = pol.actions(states)
        inside = brute_inside(normalise_states(states), Z, 0.15)
        assert 0.2 < inside.mean() < 0.9
        np.testing.assert_array_equal(gated[inside], free[inside])
        assert np.all(gated[~inside] == 0) and np.any(free[~inside] > 0)
        half = len(states) // 2                               # tables extend with new targets
        np.testing.assert_array_equal(np.concatenate([pol.actions(states[:half]),
                                                      pol.actions(states[half:])]), gated)
        m.support = Support(Z, 0.6)                           # a new support: tables rebuilt
        np.testing.assert_array_equal(
            pol.actions(states) == 0, ~brute_inside(normalise_states(states), Z, 0.6)[:, None]
            | (free == 0))
    finally:
        m.support = None
    np.testing.assert_array_equal(XCSFPolicy(m).actions(states), free)


def test_support_travels_in_files_and_merges(tmp_path, demo):
    _, Z, m = demo
    a = XCSF(6, 6, m.config)
    a.pop, a.support = m.pop, Support(Z, 0.2)
    b = XCSF(6, 6, m.config)
    b.pop, b.support = m.pop, Support(Z[::2] + 0.01, 0.2)
    back = population_file.load(population_file.save(a, tmp_path / 'a.npz'))
    np.testing.assert_array_equal(back.support.points, a.support.points)
    assert back.support.radius == 0.2 and back.info()['support_points'] == len(a.support.points)
    ab = merge([a, b])
    assert ab.support.radius == 0.2
    np.testing.assert_array_equal(ab.support.points,
                                  np.unique(np.concatenate([Z, Z[::2] + 0.01]), axis=0))
    b.support = Support(Z, 0.3)
    with pytest.raises(ValueError, match='radii'):
        merge([a, b])
    b.support = None
    with pytest.raises(ValueError, match='without supports'):
        merge([a, b])
    # a version 1 file (before supports) still loads, without a support
    p = population_file.save(b, tmp_path / 'v1.npz')
    with np.load(p) as z:
        d = {k: z[k] for k in z.files}
    d['version'] = np.array([1])
    np.savez(tmp_path / 'v1.npz', **d)
    assert population_file.load(tmp_path / 'v1.npz').support is None
    d['support_points'] = Z[:, :5]                             # a support of another width
    d['support_radius'], d['support_lead'] = np.array([0.2]), np.array([2])
    np.savez(tmp_path / 'bad.npz', **d)
    with pytest.raises(ValueError, match='support'):
        population_file.load(tmp_path / 'bad.npz')
    d['support_points'], d['support_radius'] = Z, np.array([-1.0])
    np.savez(tmp_path / 'bad.npz', **d)
    with pytest.raises(ValueError, match='bad support'):
        population_file.load(tmp_path / 'bad.npz')


def test_choose_support_keeps_the_best_scoring_radius(demo):
    _, Z, m = demo
    seen = []

    def score(model):   # prefers the radius closest to 0.2; no support scores lowest
        return -10.0 if model.support is None else -abs(model.support.radius - 0.2)
    try:
        scores = choose_support(m, Z, [0.0, 0.1, 0.25, 0.5], score,
                                lambda r, J: seen.append((r, J)))
        assert m.support.radius == 0.25 and len(m.support.points) == len(np.unique(Z, axis=0))
        assert scores == dict(seen) and set(scores) == {0.0, 0.1, 0.25, 0.5}
        assert choose_support(m, Z, [0.0, 0.3], lambda model: 1.0 if model.support is None
                              else 0.0) == {0.0: 1.0, 0.3: 0.0} and m.support is None
        assert choose_support(m, Z, [0.4], score) == {} and m.support.radius == 0.4
        assert choose_support(m, Z, [0.0], score) == {} and m.support is None
        for bad in ([], [-0.1], [np.nan]):
            with pytest.raises(ValueError, match='radii'):
                choose_support(m, Z, bad, score)
    finally:
        m.support = None


def test_workspace_targets_are_uniform_over_the_joint_box():
    q = workspace_targets(2000, seed=3)
    lo, hi = np.asarray(DEFAULT.q_min), np.asarray(DEFAULT.q_max)
    assert q.shape == (2000, 2) and np.all((q >= lo) & (q <= hi))
    assert np.all(np.abs(q.mean(0) - (lo + hi) / 2) < 0.1)
    np.testing.assert_array_equal(q, workspace_targets(2000, seed=3))
    with pytest.raises(ValueError):
        workspace_targets(0, seed=0)
