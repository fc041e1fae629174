"""Sliced matching per target (sliced_match): exact against a numpy reference of Eq. (2),
with theta variants, on one thread and in parallel, and when matches overflow the buffer."""
import numpy as np
import pytest

from xcsf_policy_node import sliced_match as sm
from xcsf_policy_node.conditions import MATCH_ACTIVITY, activity
from xcsf_policy_node.config import XCSFConfig
from xcsf_policy_node.xcsf import XCSF


@pytest.fixture(scope='module')
def model6():
    rng = np.random.default_rng(6)
    Z = rng.uniform(-1, 1, (3000, 6))
    Y = 0.5 + 0.3 * np.tanh(Z[:, :6] - Z[:, ::-1])
    return XCSF(6, 6, XCSFConfig(max_size=300)).fit(Z, Y, iterations=4000, rng=0)


def reference(m, X, W):
    """Eq. (2) with exact distances, per-state weights W (B, C, 7, 6)."""
    p = m.pop
    match = activity(X, p.view('center'), p.view('inv')) > MATCH_ACTIVITY
    pred = np.einsum('bj,bcjm->bcm', np.concatenate([np.ones((len(X), 1)), X], 1), W)
    w = match * p.view('fit')
    with np.errstate(invalid='ignore'):
        Y = np.where(w.sum(1, keepdims=True) > 0,
                     np.einsum('bc,bcm->bm', w, pred) / w.sum(1, keepdims=True), 0.0)
    return Y, match.any(1)


def grouped_states(rng, E=7, per=40):
    """(E per, 6) states: E targets (first 2 inputs) with `per` free-input draws each, some
    beyond [-1, 1]; and their group ids."""
    G = rng.uniform(-0.8, 0.8, (E, 2))
    B = rng.uniform(-1.3, 1.3, (E * per, 4))
    return np.concatenate([np.repeat(G, per, 0), B], 1), np.repeat(np.arange(E), per), G


def test_sliced_prediction_equals_reference(model6):
    m = model6
    X, group, G = grouped_states(np.random.default_rng(1))
    groups = (group, *m.candidates(G))
    Y, cov = m.predict(X, groups)
    W = np.broadcast_to(m.pop.view('W'), (len(X),) + m.pop.view('W').shape)
    Yr, cr = reference(m, X, W)
    np.testing.assert_array_equal(cov, cr)
    np.testing.assert_allclose(Y, Yr, atol=1e-10)
    assert 0.3 < cr.mean() < 1.0
    one = np.concatenate([m.predict(X[b:b + 1], (group[b:b + 1], *groups[1:]))[0]
                          for b in range(0, len(X), 23)])           # serial, one by one
    np.testing.assert_allclose(one, Y[::23], atol=1e-12)
    with pytest.raises(ValueError, match='groups fix'):
        m.candidates(np.zeros((1, 6)))


def test_sliced_variants_and_overflowing_matches(model6):
    m = model6
    rng = np.random.default_rng(2)
    X, group, G = grouped_states(rng, E=5, per=30)
    thetas = m.get_theta() + 0.05 * rng.standard_normal((3, m.n_theta))
    variant = np.arange(len(X)) % 3
    (table,) = m.candidates(G)
    Y = m.predict_variants(X, variant, thetas, (group, table))
    ref = m.predict_variants(X, variant, thetas)          # ungrouped quadratic-form path
    np.testing.assert_allclose(Y, ref, atol=1e-10)
    W = thetas.reshape(3, m.pop.size, 7, 6)[variant]
    np.testing.assert_allclose(Y, reference(m, X, W)[0], atol=1e-10)
    p = m.pop
    for parallel in (True, False):                        # 2 kept, the rest spill over
        Ys, cs = sm.predict_sliced(X, group, table, p.view('fit'), thetas, variant,
                                   m.config.prediction_offset, 6, parallel=parallel,
                                   hit_cap=2)
        np.testing.assert_allclose(Ys, Y, atol=1e-12)


def test_pass2_in_classifier_order_is_bit_identical(model6, monkeypatch):
    """Pass 2 visits each segment's (classifier, state) pairs in classifier order: every
    state must get exactly the per-state loop's sums (the serial path), however the
    variants' states are cut into segments."""
    m = model6
    rng = np.random.default_rng(4)
    X, group, G = grouped_states(rng, E=6, per=50)
    thetas = m.get_theta() + 0.05 * rng.standard_normal((4, m.n_theta))
    variant = rng.integers(0, 4, len(X))
    (table,) = m.candidates(G)
    args = (X, group, table, m.pop.view('fit'), thetas, variant, m.config.prediction_offset, 6)
    Y1, c1 = sm.predict_sliced(*args, parallel=False)
    for seg in (1000, 7, 1):
        monkeypatch.setattr(sm, 'SEGMENT', seg)
        Y, c = sm.predict_sliced(*args, parallel=True)
        np.testing.assert_array_equal(Y, Y1)
        np.testing.assert_array_equal(c, c1)
    vorder, cuts = sm._segments(variant, np.zeros(len(X), np.int64))
    assert np.all(np.diff(variant[vorder]) >= 0) and np.all(np.diff(cuts) <= 1)


def test_chunk_screen_keeps_every_match_and_prunes(model6):
    """Pass 1 screens chunks of nearby states as a whole (sliced_match._screen): every
    candidate that matches a state of the chunk must pass, and on tight chunks (the states
    of one target's episodes at one step) most of the others must not."""
    m = model6
    rng = np.random.default_rng(5)
    G = rng.uniform(-0.5, 0.5, (4, 2))
    (table,) = m.candidates(G)
    kept = total = 0
    for e in range(len(G)):
        c0, c1 = table.off[e], table.off[e + 1]
        C = c1 - c0
        cT = table.coef[sm.PAD * c0:sm.PAD * c1].reshape(sm.PAD, C)
        T = table.screen[sm.SCREEN * c0:sm.SCREEN * c1].reshape(sm.SCREEN, C)
        for spread in (0.02, 0.2, 1.0):
            for _ in range(10):
                B = rng.uniform(-1, 1, 4) + spread * rng.uniform(-1, 1, (sm.CHUNK, 4))
                X = np.concatenate([np.repeat(G[e:e + 1], sm.CHUNK, 0), B], 1)
                Phi = np.empty((sm.CHUNK, sm.PAD))
                sm._features(X, 2, Phi)
                matched = np.flatnonzero(((Phi @ cT) < 1.0).any(0))
                surv = np.empty(C, np.int64)
                n = sm._screen(X, 2, np.arange(sm.CHUNK), 0, sm.CHUNK, T,
                               np.zeros(8 * ((C + 7) // 8), np.uint8), surv)
                assert set(matched) <= set(surv[:n])
                assert np.all(np.diff(surv[:n]) > 0)
                if spread == 0.02:
                    kept, total = kept + n, total + C
    assert kept < 0.5 * total
    C = table.off[1] - table.off[0]                       # a chunk that keeps everything
    T = table.screen[:sm.SCREEN * C].reshape(sm.SCREEN, C)
    X = np.concatenate([np.repeat(G[:1], 2, 0), [[-9.0] * 4, [9.0] * 4]], 1)
    buf = np.full(C + 8, -7, np.int64)                    # surv = buf[:C], a sentinel after
    n = sm._screen(X, 2, np.arange(2), 0, 2, T, np.zeros(8 * ((C + 7) // 8), np.uint8), buf[:C])
    assert n == C and np.array_equal(buf[:C], np.arange(C)) and np.all(buf[C:] == -7)


def test_clustered_states_equal_reference(model6):
    """States in tight clusters per target (as in CEPS episodes): the screened pass 1 and
    the k-d chunking give exactly the reference's matches and predictions."""
    m = model6
    rng = np.random.default_rng(8)
    E, per = 5, 70
    G = rng.uniform(-0.6, 0.6, (E, 2))
    centres = rng.uniform(-0.9, 0.9, (E * 3, 4))
    B = np.repeat(centres, per // 3 + 1, 0)[:E * per] + 0.03 * rng.standard_normal((E * per, 4))
    X = np.concatenate([np.repeat(G, per, 0), B], 1)
    group = np.repeat(np.arange(E), per)
    perm = rng.permutation(len(X))                        # groups interleaved, as in a batch
    X, group = X[perm], group[perm]
    thetas = m.get_theta() + 0.05 * rng.standard_normal((3, m.n_theta))
    variant = rng.integers(0, 3, len(X))
    Y = m.predict_variants(X, variant, thetas, (group, *m.candidates(G)))
    W = thetas.reshape(3, m.pop.size, 7, 6)[variant]
    Yr, cr = reference(m, X, W)
    np.testing.assert_allclose(Y, Yr, atol=1e-10)
    assert 0.3 < cr.mean()


def test_trial_line_matches_each_state_once_bit_for_bit(model6):
    """predict_sliced_line (each state matched once) equals mu's prediction plus scale times
    the direction's, bit for bit, also where matches spill over the buffer; so does
    XCSF.predict_line against two predict_variants."""
    m = model6
    rng = np.random.default_rng(5)
    X, group, G = grouped_states(rng, E=6, per=50)
    thetas = np.vstack([m.get_theta(), 0.05 * rng.standard_normal((3, m.n_theta))])
    variant = 1 + rng.integers(0, 3, len(X))
    scale = rng.choice([0.0, 0.25, 2.0], len(X))
    zero = np.zeros(len(X), np.int64)
    (table,) = m.candidates(G)
    fit, x0 = m.pop.view('fit'), m.config.prediction_offset
    for cap in (sm.HIT_CAP, 2):
        Y0 = sm.predict_sliced(X, group, table, fit, thetas, zero, x0, 6, hit_cap=cap)[0]
        Yd = sm.predict_sliced(X, group, table, fit, thetas, variant, x0, 6, hit_cap=cap)[0]
        Y = sm.predict_sliced_line(X, group, table, fit, thetas, variant, scale, x0, 6,
                                   hit_cap=cap)
        np.testing.assert_array_equal(Y, Y0 + scale[:, None] * Yd)
    groups = (group, table)
    two = m.predict_variants(X, zero, thetas, groups) + \
        scale[:, None] * m.predict_variants(X, variant, thetas, groups)
    np.testing.assert_array_equal(m.predict_line(X, variant, thetas, scale, groups), two)
    small = m.predict_variants(X[:5], zero[:5], thetas) + \
        scale[:5, None] * m.predict_variants(X[:5], variant[:5], thetas)   # ungrouped
    np.testing.assert_array_equal(m.predict_line(X[:5], variant[:5], thetas, scale[:5]),
                                  small)
    with pytest.raises(ValueError, match=r'variant must be \(B,\) with values in \[0, K\)'):
        m.predict_line(X, variant + 5, thetas, scale, groups)
