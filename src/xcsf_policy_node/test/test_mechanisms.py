"""Unit tests of each XCSF mechanism: matching, covering, RLS, fitness, GA operators,
subsumption, deletion."""
import numpy as np
import pytest

from xcsf_policy_node import conditions as cd
from xcsf_policy_node.config import XCSFConfig, paper
from xcsf_policy_node.ga import run_ga
from xcsf_policy_node.population import Population, enforce_limit, match_set, new_row
from xcsf_policy_node.predictions import batch_least_squares, extend, reset_gain, rls_update
from xcsf_policy_node.xcsf import XCSF


def random_population(n=3, m=2, C=40, seed=0, max_size=100):
    rng = np.random.default_rng(seed)
    pop = Population(n, m, max_size)
    hp = XCSFConfig(max_size=max_size).hp_vector()
    g = np.random.default_rng(seed)
    for _ in range(C):
        i = new_row(pop.arrays())
        cd.cover(rng.uniform(-1, 1, n), hp, g, pop.center[i], pop.stretch[i], pop.angles[i])
        pop.stretch[i] *= 0.5
        cd.set_shape(pop.stretch[i], pop.angles[i], pop.inv[i], pop.fwd[i], pop.hw[i])
        pop.num[i], pop.fit[i], pop.setsize[i] = 1, 0.01, 1.0
        reset_gain(pop.P[i], 1000.0)
    pop.meta[1] = C
    return pop, hp


def test_config_defaults_and_paper_preset():
    c = XCSFConfig()
    assert (c.epsilon0, c.beta, c.alpha, c.nu, c.theta_ga, c.tournament) == (0.01, 0.1, 1, 5, 50, 0.4)
    p = paper()
    assert (p.iterations, p.max_size, p.beta, p.compaction) == (100_000, 6400, 1.0, False)
    with pytest.raises(ValueError):
        XCSFConfig(beta=0.0)
    with pytest.raises(ValueError):
        XCSFConfig(compaction=True)
    assert XCSFConfig.from_dict(p.as_dict()) == p


def test_shape_matrices_and_rotation():
    rng = np.random.default_rng(1)
    n = 4
    s, a = rng.uniform(0.1, 1, n), rng.uniform(0, 2 * np.pi, cd.n_angles(n))
    inv, fwd, hw = np.zeros((n, n)), np.zeros((n, n)), np.zeros(n)
    cd.set_shape(s, a, inv, fwd, hw)
    R = cd.rotation(a, n)
    np.testing.assert_allclose(R @ R.T, np.eye(n), atol=1e-12)
    np.testing.assert_allclose(inv @ fwd, np.eye(n), atol=1e-12)
    # surface points c + fwd u (|u| = 1) have d^2 = 1 and lie inside the bounding box
    u = rng.normal(size=(500, n))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    pts = u @ fwd.T
    d2 = np.sum((pts @ inv.T) ** 2, 1)
    np.testing.assert_allclose(d2, 1.0, rtol=1e-10)
    assert np.all(np.abs(pts) <= hw + 1e-12)
    assert np.max(np.abs(pts), 0) == pytest.approx(hw, rel=0.1)   # the box is tight


def test_matching_equals_activity_threshold():
    pop, _ = random_population()
    rng = np.random.default_rng(2)
    X = rng.uniform(-1, 1, (300, 3))
    phi = cd.activity(X, pop.view('center'), pop.view('inv'))
    out = np.empty(pop.num.size, np.int64)
    for b in range(len(X)):
        k = match_set(pop.arrays(), X[b], out)
        assert set(out[:k]) == set(np.flatnonzero(phi[b] > cd.MATCH_ACTIVITY))
    assert 0 < (phi > cd.MATCH_ACTIVITY).mean() < 1   # the test is not vacuous


def test_covering_matches_its_input():
    hp = XCSFConfig().hp_vector()
    g = np.random.default_rng(3)
    for _ in range(50):
        x = g.uniform(-1, 1, 6)
        c, s, a = np.zeros(6), np.zeros(6), np.zeros(15)
        cd.cover(x, hp, g, c, s, a)
        inv, fwd, hw = np.zeros((6, 6)), np.zeros((6, 6)), np.zeros(6)
        cd.set_shape(s, a, inv, fwd, hw)
        assert cd.matches(x, c, inv, hw)
        assert np.all((s >= 0.02) & (s <= 2.0)) and np.all((a >= 0) & (a < 2 * np.pi))
    # an empty population covers at the first sample: one classifier that matches it
    m = XCSF(2, 1, XCSFConfig(max_size=10))
    m.fit(np.array([[0.3, -0.2]]), np.array([[1.0]]), iterations=1, rng=0)
    assert m.pop.size == 1 and m.predict(np.array([[0.3, -0.2]]))[1][0]


def test_rls_equals_batch_least_squares():
    rng = np.random.default_rng(4)
    X = rng.uniform(-1, 1, (200, 3))
    Y = X @ rng.normal(size=(3, 2)) + 0.5 + 0.05 * rng.normal(size=(200, 2))
    W, P = np.zeros((4, 2)), np.zeros((4, 4))
    reset_gain(P, 1000.0)
    xt, tp, ty = np.zeros(4), np.zeros(4), np.zeros(2)
    for x, y in zip(X, Y):
        extend(x, 1.0, xt)
        rls_update(W, P, xt, y, 1.0, tp, ty)
    np.testing.assert_allclose(W, batch_least_squares(X, Y, 1.0, 1000.0), atol=1e-8)
    Xt = np.concatenate([np.ones((200, 1)), X], 1)
    np.testing.assert_allclose(P, np.linalg.inv(Xt.T @ Xt + np.eye(4) / 1000), atol=1e-8)


def test_error_and_fitness_update():
    """One iteration on two classifiers that both match: errors (after the RLS step),
    accuracy kappa and relative fitness as the XCSF update rules say."""
    cfg = XCSFConfig(max_size=10, beta=0.5, theta_ga=1e9)
    m = XCSF(1, 1, cfg)
    pop = m.pop
    for i, (w0, err, num) in enumerate([(0.0, 0.02, 1), (0.99, 0.001, 3)]):
        pop.center[i], pop.stretch[i] = 0.0, 1.5
        cd.set_shape(pop.stretch[i], pop.angles[i], pop.inv[i], pop.fwd[i], pop.hw[i])
        pop.W[i] = [[w0], [0.0]]
        reset_gain(pop.P[i], 1000.0)
        pop.num[i], pop.exp[i], pop.err[i], pop.fit[i], pop.setsize[i] = num, 10, err, 0.2, 4
    pop.meta[:] = [2, 4, 0]
    W0, P0 = pop.W[:2].copy(), pop.P[:2].copy()
    m.fit(np.array([[0.0]]), np.array([[1.0]]), iterations=1, rng=0)
    # error of the prediction after the RLS step (JavaXCSF), summed over outputs
    post = []
    for i in range(2):
        W, P = W0[i].copy(), P0[i].copy()
        rls_update(W, P, np.array([1.0, 0.0]), np.array([1.0]), 1.0, np.zeros(2), np.zeros(1))
        np.testing.assert_allclose(pop.W[i], W)
        post.append(abs(1.0 - W[0, 0]))
    assert 0 < post[0] < 0.01 and 0 < post[1] < 1e-4
    e = np.array([0.02 + 0.5 * (post[0] - 0.02), 0.001 + 0.5 * (post[1] - 0.001)])
    np.testing.assert_allclose(pop.err[:2], e)
    kappa = np.where(e < 0.01, 1.0, (e / 0.01) ** -5.0)
    rel = kappa * [1, 3] / np.sum(kappa * [1, 3])
    np.testing.assert_allclose(pop.fit[:2], 0.2 + 0.5 * (rel - 0.2))
    np.testing.assert_allclose(pop.setsize[:2], 4 + 0.5 * (4 - 4))
    assert list(pop.exp[:2]) == [11, 11]


def test_ga_operators_keep_conditions_valid():
    pop, hp = random_population(n=4, C=30, seed=5)
    g = np.random.default_rng(6)
    mset = np.arange(30, dtype=np.int64)
    for t in range(200):
        run_ga(pop.arrays(), hp, g, mset[:min(pop.size, 30)], min(pop.size, 30), t)
        enforce_limit(pop.arrays(), hp, g)
    s = pop.size
    assert pop.micro <= 100 and pop.num[:s].sum() == pop.micro
    c, st = pop.view('center'), pop.view('stretch')
    assert np.all((c >= -1) & (c <= 1)) and np.all(st >= 0.02)
    assert np.all((pop.view('angles') >= 0) & (pop.view('angles') < 2 * np.pi))
    for i in range(s):
        inv, fwd, hw = np.zeros((4, 4)), np.zeros((4, 4)), np.zeros(4)
        cd.set_shape(pop.stretch[i], pop.angles[i], inv, fwd, hw)
        np.testing.assert_allclose(inv, pop.inv[i], atol=1e-12)
        np.testing.assert_allclose(hw, pop.hw[i], atol=1e-12)
    assert np.all(pop.view('exp')[30:] == 0) if s > 30 else True


def test_crossover_swaps_alleles():
    hp = XCSFConfig().hp_vector()
    g = np.random.default_rng(7)
    c1, s1, a1 = np.zeros(6), np.ones(6), np.zeros(15)
    c2, s2, a2 = np.ones(6), 2 * np.ones(6), np.ones(15)
    assert cd.crossover(hp, g, c1, s1, a1, c2, s2, a2)
    assert np.all(c1 + c2 == 1) and np.all(s1 + s2 == 3) and np.all(a1 + a2 == 1)
    assert 0 < c1.sum() < 6


def test_subsumption():
    n = 2
    big = dict(s=np.array([0.8, 0.5]), a=np.array([0.3]))
    mats = {}
    for name, s, a in [('big', big['s'], big['a']), ('small', big['s'] * 0.5, np.array([1.0]))]:
        inv, fwd, hw = np.zeros((n, n)), np.zeros((n, n)), np.zeros(n)
        cd.set_shape(s, a, inv, fwd, hw)
        mats[name] = (inv, fwd)
    c = np.zeros(n)
    assert cd.contains(c, mats['big'][0], c + 0.05, mats['small'][1])
    assert not cd.contains(c, mats['big'][0], c + 0.7, mats['small'][1])
    assert not cd.contains(c, mats['small'][0], c, mats['big'][1])
    # a GA event whose parent is an accurate, experienced subsumer: offspring absorbed
    cfg = XCSFConfig(max_size=100, p_mutation=0.0, p_crossover=0.01)
    for exp, grows in [(100, False), (5, True)]:
        pop, hp = random_population(n=2, C=1, seed=8)
        hp = cfg.hp_vector()
        pop.exp[0], pop.err[0] = exp, 0.001
        run_ga(pop.arrays(), hp, np.random.default_rng(9), np.array([0]), 1, 10)
        assert pop.micro == 3
        assert pop.size == (3 if grows else 1)


def test_deletion_keeps_population_size():
    rng = np.random.default_rng(10)
    X = rng.uniform(-1, 1, (500, 2))
    Y = np.sin(3 * X[:, :1])
    m = XCSF(2, 1, XCSFConfig(max_size=50, min_stretch=0.001, cover_range=0.05))
    sizes = []
    m.fit(X, Y, iterations=3000, rng=0, callback=lambda p: sizes.append(p.micro),
          report_every=100)
    assert max(sizes) <= 50 and sizes[-1] == 50
    assert m.pop.num[:m.pop.size].sum() == m.pop.micro and np.all(m.pop.view('num') >= 1)
