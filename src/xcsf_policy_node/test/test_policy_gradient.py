"""The surrogate's gradient through the closed loop: finite differences, recording, wire format."""
from __future__ import annotations

import numpy as np
import pytest

from arm_sim_node.episodes import run_episodes
from arm_sim_node.noise import episode_keys
from arm_sim_node.task import test_targets as grid_targets
from xcsf_policy_node import gradient_msg
from xcsf_policy_node import policy_gradient as pg
from xcsf_policy_node import population_file
from xcsf_policy_node.policy import XCSFPolicy
from tests.support import tiny_population


@pytest.fixture(scope='module')
def model(tmp_path_factory):
    return population_file.load(tiny_population(tmp_path_factory.mktemp('pop') / 'tiny.npz'))


def play(model, theta, q, keys, H):
    saved = model.get_theta()
    model.set_theta(theta)
    try:
        pol = XCSFPolicy(model)
        return run_episodes(lambda s, i: pol.actions(s), q, keys=keys, horizon=H, record=True)
    finally:
        model.set_theta(saved)


def played_gradients(model, theta, q, keys, H, w_close=0.0):
    """(the episodes played with theta, their gradients)."""
    r = play(model, theta, q, keys, H)
    return r, pg.episode_gradients(model, theta, pg.Recorded.from_arrays(r.states, r.steps, keys),
                                   w_close=w_close)


def surrogate_sum(model, theta, q, keys, H, w_close=0.0):
    r = play(model, theta, q, keys, H)
    return pg.surrogate(r.states, r.actions, r.steps, w_close=w_close).sum()


@pytest.mark.parametrize('H, w_close', [(50, 0.0), (300, 0.0), (300, 500.0)])
def test_gradient_matches_finite_differences(model, H, w_close):
    """Directional derivative along a random direction over every weight the episodes touch:
    relative error below 1e-6 (measured 2e-10 at H = 50, 7e-10 at H = 300 with h = 1e-6),
    with the closest approach's cost too."""
    q = grid_targets().q[::20]
    keys = episode_keys(3, np.arange(len(q)))
    th0 = model.get_theta()
    r, grads = played_gradients(model, th0, q, keys, H, w_close)
    assert np.allclose(grads.surrogate, pg.surrogate(r.states, r.actions, r.steps,
                                                     w_close=w_close), atol=1e-9)
    g = grads.total(model.pop.size)
    v = np.where(g != 0, np.random.default_rng(0).standard_normal(g.size), 0.0)
    h = 1e-6
    fd = (surrogate_sum(model, th0 + h * v, q, keys, H, w_close)
          - surrogate_sum(model, th0 - h * v, q, keys, H, w_close)) / (2 * h)
    assert abs(g @ v - fd) <= 1e-6 * abs(fd)


def test_a_few_steps_raise_the_surrogate(model):
    q = grid_targets().q[::20]
    keys = episode_keys(5, np.arange(len(q)))
    theta = model.get_theta()
    S0 = surrogate_sum(model, theta, q, keys, 100)
    for _ in range(5):
        g = played_gradients(model, theta, q, keys, 100)[1].total(model.pop.size)
        theta = theta + 1e-4 * g / np.abs(g).max()
    assert surrogate_sum(model, theta, q, keys, 100) > S0


def test_leak_passes_gradient_through_the_clip_only(model):
    """leak 0 is the exact gradient; leak > 0 lets a pseudo-gradient through where the clip
    holds an output that classifiers predict (offsets lowered so that some are) and leaves S
    as it is."""
    q = grid_targets().q[::20]
    keys = episode_keys(3, np.arange(len(q)))
    W = model.get_theta().reshape(model.pop.size, model.n_in + 1, model.n_out).copy()
    W[:, 0] -= 0.3
    th0 = W.ravel()
    r = play(model, th0, q, keys, 100)
    rec = pg.Recorded.from_arrays(r.states, r.steps, keys)
    size = model.pop.size
    exact = pg.episode_gradients(model, th0, rec)
    g0, g1, g2 = (pg.episode_gradients(model, th0, rec, leak=v).total(size)
                  for v in (0.0, 0.5, 1.0))
    assert np.array_equal(g0, exact.total(size))
    assert not np.allclose(g1, g0) and not np.allclose(g2, g1)
    assert np.array_equal(pg.episode_gradients(model, th0, rec, leak=1.0).surrogate,
                          exact.surrogate)


def test_recorder_rows_give_the_same_gradients(model):
    """Rows in any order, some twice (a repeated state message), as a policy node sees them."""
    q = grid_targets().q[::30]
    keys = episode_keys(1, np.arange(len(q)))
    th0 = model.get_theta()
    r, ref = played_gradients(model, th0, q, keys, 80)
    rec = pg.EpisodeRecorder()
    for t in reversed(range(80)):
        live = np.flatnonzero(t < r.steps)
        rec.add(live + 100, np.full(live.size, t), r.states[live, t], r.actions[live, t])
        if t == 40:
            rec.add(live + 100, np.full(live.size, t), r.states[live, t], r.actions[live, t])
    order = np.arange(len(q))[::-1]
    got = pg.episode_gradients(model, th0, rec.take(order + 100, keys[order], 0.02))
    assert rec.rows == 0
    back = got.subset(np.argsort(order))
    assert np.allclose(back.surrogate, ref.surrogate, atol=1e-12)
    assert np.allclose(back.total(model.pop.size), ref.total(model.pop.size), atol=1e-12)
    with pytest.raises(ValueError, match='incomplete'):
        rec.add([7], [1], r.states[0, 1][None], r.actions[0, 1][None])
        rec.take([7], keys[:1], 0.02)


def test_wire_format_round_trip_and_bad_messages(model):
    q = grid_targets().q[::40]
    keys = episode_keys(2, np.arange(len(q)))
    th0 = model.get_theta()
    r, grads = played_gradients(model, th0, q, keys, 30)
    res = np.column_stack([np.arange(len(q)), r.J, r.reached, r.steps, r.final_distance])
    dims, data = gradient_msg.to_fields(4, res, grads)
    it, res2, g2 = gradient_msg.from_fields(dims, data)
    assert it == 4 and np.array_equal(res, res2)
    assert np.array_equal(g2.cls, grads.cls) and np.array_equal(g2.grad, grads.grad)
    with pytest.raises(ValueError, match='not an episode-gradient'):
        gradient_msg.from_fields([('header', 5, 5)], np.zeros(5))
    bad = list(dims)
    bad[4] = ('cls', dims[4][1] - 1, dims[4][2] - 1)
    with pytest.raises(ValueError):
        gradient_msg.from_fields(bad, np.frombuffer(data, np.float64)[:-1])
