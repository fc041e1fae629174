"""Learning to a stated error, determinism, theta and variant prediction, files, policy."""
import numpy as np
import pytest

from xcsf_policy_node import population_file
from xcsf_policy_node.config import XCSFConfig
from xcsf_policy_node.policy import XCSFPolicy, normalise_states
from xcsf_policy_node.xcsf import XCSF


def rmse(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)))


@pytest.fixture(scope='module')
def sine_model():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (4000, 2))
    Y = np.stack([np.sin(np.pi * X[:, 0]) * X[:, 1], 0.5 + 0.3 * np.cos(2 * X[:, 1])], 1)
    m = XCSF(2, 2, XCSFConfig(max_size=400))
    prog = []
    m.fit(X, Y, iterations=20_000, rng=1, callback=prog.append, report_every=5000)
    return m, X, Y, prog


def test_learns_a_linear_function():
    rng = np.random.default_rng(1)
    X = rng.uniform(-1, 1, (2000, 3))
    Y = X @ np.array([[0.3, -0.1], [0.5, 0.2], [-0.2, 0.4]]) + 0.25
    m = XCSF(3, 2, XCSFConfig(max_size=100)).fit(X, Y, iterations=3000, rng=0)
    Xt = rng.uniform(-0.9, 0.9, (1000, 3))
    Yh, cov = m.predict(Xt)
    assert cov.mean() > 0.99
    assert rmse(Yh[cov], (Xt @ np.array([[0.3, -0.1], [0.5, 0.2], [-0.2, 0.4]]) + 0.25)[cov]) < 1e-3


def test_learns_a_nonlinear_function(sine_model):
    m, X, Y, prog = sine_model
    rng = np.random.default_rng(2)
    Xt = rng.uniform(-1, 1, (2000, 2))
    Yt = np.stack([np.sin(np.pi * Xt[:, 0]) * Xt[:, 1], 0.5 + 0.3 * np.cos(2 * Xt[:, 1])], 1)
    Yh, cov = m.predict(Xt)
    assert cov.mean() > 0.99
    assert rmse(Yh, Yt) < 0.03          # stated error: RMSE < 0.03 (outputs span ~[-1, 1])
    # progress: iteration count, sizes, falling mean error
    assert [p.iteration for p in prog] == [5000, 10000, 15000, 20000]
    assert all(p.micro <= 400 and p.size <= p.micro for p in prog)
    assert prog[-1].mean_error < prog[0].mean_error


def test_same_seed_same_population():
    rng = np.random.default_rng(3)
    X = rng.uniform(-1, 1, (500, 2))
    Y = np.sin(3 * X[:, :1])
    a = XCSF(2, 1, XCSFConfig(max_size=80)).fit(X, Y, iterations=2000, rng=5)
    b = XCSF(2, 1, XCSFConfig(max_size=80)).fit(X, Y, iterations=2000, rng=5)
    c = XCSF(2, 1, XCSFConfig(max_size=80)).fit(X, Y, iterations=2000, rng=6)
    for f in ('center', 'stretch', 'angles', 'W', 'fit', 'num'):
        np.testing.assert_array_equal(a.pop.view(f), b.pop.view(f))
    assert a.pop.size != c.pop.size or not np.array_equal(a.pop.view('center'), c.pop.view('center'))


def test_default_action_where_nothing_matches():
    m = XCSF(2, 3, XCSFConfig(max_size=10, cover_range=0.01))
    m.fit(np.array([[-0.9, -0.9]]), np.array([[1.0, 1.0, 1.0]]), iterations=5, rng=0)
    Y, cov = m.predict(np.array([[0.9, 0.9], [-0.9, -0.9]]))
    assert not cov[0] and np.all(Y[0] == 0)
    assert cov[1] and np.allclose(Y[1], 1.0, atol=1e-2)


def test_theta_round_trip_and_effect(sine_model):
    m, X, _, _ = sine_model
    th = m.get_theta()
    assert th.shape == (m.pop.size * 3 * 2,) == (m.n_theta,)
    Y0, _ = m.predict(X[:200])
    m.set_theta(th + 0.0)
    np.testing.assert_array_equal(m.predict(X[:200])[0], Y0)
    # adding c to every bias weight of output 0 shifts output 0 by c where covered
    th2 = th.reshape(m.pop.size, 3, 2).copy()
    th2[:, 0, 0] += 0.1
    m.set_theta(th2.ravel())
    Y1, cov = m.predict(X[:200])
    np.testing.assert_allclose((Y1 - Y0)[cov], np.tile([0.1, 0.0], (cov.sum(), 1)), atol=1e-12)
    m.set_theta(th)
    with pytest.raises(ValueError):
        m.set_theta(th[:-1])


def test_variant_prediction_equals_one_by_one(sine_model):
    m, X, _, _ = sine_model
    rng = np.random.default_rng(4)
    th = m.get_theta()
    thetas = th + 0.05 * rng.standard_normal((5, th.size))
    variant = rng.integers(0, 5, 300)
    Yv = m.predict_variants(X[:300], variant, thetas)
    one = np.empty_like(Yv)
    for b in range(300):
        m.set_theta(thetas[variant[b]])
        one[b] = m.predict(X[b:b + 1])[0][0]
    m.set_theta(th)
    np.testing.assert_allclose(Yv, one, atol=1e-12)
    with pytest.raises(ValueError):
        m.predict_variants(X[:3], np.array([0, 1, 5]), thetas)


def test_save_load_predicts_identically(tmp_path, sine_model):
    m, X, _, _ = sine_model
    p = population_file.save(m, tmp_path / 'pop')
    assert p.name == 'pop.npz'
    m2 = population_file.load(p, n_in=2, n_out=2)
    np.testing.assert_array_equal(m2.predict(X)[0], m.predict(X)[0])
    assert m2.config == m.config and m2.pop.time == m.pop.time
    with pytest.raises(ValueError, match='expected'):
        population_file.load(p, n_in=6)
    bad = tmp_path / 'trunc.npz'
    bad.write_bytes(p.read_bytes()[:len(p.read_bytes()) // 2])
    with pytest.raises(ValueError, match='readable'):
        population_file.load(bad)
    foreign = tmp_path / 'foreign.npz'
    np.savez(foreign, a=np.zeros(3))
    with pytest.raises(ValueError, match='not an XCSF population'):
        population_file.load(foreign)
    with pytest.raises(FileNotFoundError):
        population_file.load(tmp_path / 'missing.npz')


def test_policy_normalisation_and_callable():
    S = np.array([[-0.6, 3.0, 2.6, -0.2, 100.0, -50.0]])
    np.testing.assert_allclose(normalise_states(S), [[-1, 1, 1, -1, 1, -0.5]])
    rng = np.random.default_rng(5)
    Z = rng.uniform(-1, 1, (3000, 6))
    Y = 0.5 + 0.6 * np.sin(Z[:, :6])     # exceeds [0, 1]: the policy clips
    m = XCSF(6, 6, XCSFConfig(max_size=300)).fit(Z, Y, iterations=3000, rng=0)
    q = np.array([[0.5, 1.0], [1.5, 2.0]])
    S = np.concatenate([np.repeat(q, 50, 0), rng.uniform(0, 2, (100, 2)),
                        rng.normal(0, 5, (100, 2))], 1)
    pol = XCSFPolicy(m)
    U = pol(S, np.arange(100))
    ref, _ = m.predict(normalise_states(S))
    np.testing.assert_allclose(U, np.clip(ref, 0, 1), atol=1e-12)
    assert U.min() >= 0 and U.max() <= 1
    # one target at a time (a single episode's states, one by one) as within the mixed batch
    fresh = XCSFPolicy(m)
    np.testing.assert_allclose(np.concatenate([fresh(S[b:b + 1], [b]) for b in (0, 49, 60)]),
                               U[[0, 49, 60]], atol=1e-12)
    np.testing.assert_allclose(fresh(S[50:100], np.arange(50)), U[50:100], atol=1e-12)
    thetas = m.get_theta() + 0.1 * rng.standard_normal((3, m.n_theta))
    vpol = XCSFPolicy(m, thetas, lambda e: e % 3)
    Uv = vpol(S, np.arange(100))
    ref = m.predict_variants(normalise_states(S), np.arange(100) % 3, thetas)
    np.testing.assert_allclose(Uv, np.clip(ref, 0, 1), atol=1e-12)


def test_six_input_paths_agree_with_numpy_reference():
    """6-D: matrix-product batch path, single-state quadratic-form path and a numpy
    reference of Eq. (2) (exact distances) give the same predictions and coverage."""
    from xcsf_policy_node.conditions import MATCH_ACTIVITY, activity
    rng = np.random.default_rng(6)
    Z = rng.uniform(-1, 1, (3000, 6))
    Y = 0.5 + 0.3 * np.tanh(Z[:, :6] - Z[:, ::-1])
    m = XCSF(6, 6, XCSFConfig(max_size=300)).fit(Z, Y, iterations=4000, rng=0)
    Xq = np.concatenate([rng.uniform(-1, 1, (300, 6)), rng.uniform(-4, 4, (100, 6))])
    Yb, cb = m.predict(Xq)
    one = [m.predict(Xq[b:b + 1]) for b in range(40)]
    np.testing.assert_allclose(np.concatenate([o[0] for o in one]), Yb[:40], atol=1e-12)
    np.testing.assert_array_equal(np.concatenate([o[1] for o in one]), cb[:40])
    p = m.pop
    match = activity(Xq, p.view('center'), p.view('inv')) > MATCH_ACTIVITY      # (B, C)
    Xt = np.concatenate([np.ones((len(Xq), 1)), Xq], 1)
    pred = np.einsum('bj,cjm->bcm', Xt, p.view('W'))
    w = match * p.view('fit')
    with np.errstate(invalid='ignore'):
        ref = np.where(w.sum(1, keepdims=True) > 0,
                       np.einsum('bc,bcm->bm', w, pred) / w.sum(1, keepdims=True), 0.0)
    np.testing.assert_array_equal(cb, match.any(1))
    assert 0.5 < cb.mean() < 1.0
    np.testing.assert_allclose(Yb, ref, atol=1e-10)
