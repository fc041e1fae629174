"""Task, noise and the batched episode runner: reach test, J, seeds, batching invariance."""
from __future__ import annotations

import numpy as np
import pytest

from arm_sim_node import plant
from arm_sim_node.episodes import ArmBatch, run_episodes
from arm_sim_node.noise import episode_keys, episode_noise, gaussian_vector
from arm_sim_node.task import (LEARNING_MEAN, TASK, discounted_return, learning_targets,
                               policy_state, reduced_indices, targets_from_xy)
from arm_sim_node.task import test_targets as grid_targets  # not collected as a test

Q0 = np.array(plant.DEFAULT.q_start)


def const_policy(u):
    u = np.asarray(u, dtype=float)
    return lambda s, idx: np.broadcast_to(u, (len(s), 6))


def pd_policy(s, idx):
    """A crude joint-space controller (enough to reach some targets): flex/extend on error."""
    e = s[:, :2] - s[:, 2:4] - 0.05 * s[:, 4:]
    u = np.zeros((len(s), 6))
    u[:, 0], u[:, 1] = np.clip(2 * e[:, 0], 0, 1), np.clip(-2 * e[:, 0], 0, 1)
    u[:, 2], u[:, 3] = np.clip(3 * e[:, 1], 0, 1), np.clip(-3 * e[:, 1], 0, 1)
    return u + 0.01 * (idx[:, None] % 3)   # depends on the episode index too


def test_task_constants():
    assert TASK.alpha == pytest.approx(0.4) and TASK.gamma == pytest.approx(np.exp(-0.002))
    assert TASK.beta == pytest.approx(40 * np.exp(-0.002)) and TASK.horizon == 1000


def test_target_sets():
    test = grid_targets()
    assert len(test) == 121 and test.q.shape == (121, 2)
    assert test.q[0].tolist() == [-0.6, -0.2] and test.q[-1].tolist() == [2.6, 3.0]
    assert test.q[1] == pytest.approx([-0.6, 0.12])   # q1 major
    red = reduced_indices(test)
    assert len(red) == 13
    assert np.all(np.linalg.norm(test.xy[red] - LEARNING_MEAN, axis=1) <= 0.2)
    learn = learning_targets(0)
    assert len(learn) == 100 and np.all(learn.q[:, 1] > 0)
    assert np.all((learn.q >= plant.DEFAULT.q_min) & (learn.q <= plant.DEFAULT.q_max))
    assert plant.forward_kinematics(learn.q) == pytest.approx(learn.xy)
    assert np.array_equal(learning_targets(0).xy, learn.xy)
    assert not np.array_equal(learning_targets(1).xy, learn.xy)
    assert np.linalg.norm(learn.xy.mean(0) - LEARNING_MEAN) < 0.05
    with pytest.raises(ValueError):
        targets_from_xy([[2.0, 0.0]])


def test_policy_state_order():
    s = policy_state(np.array([[1.0, 2.0]]), np.array([[3.0, 4, 5, 6]]))
    assert s.tolist() == [[1, 2, 3, 4, 5, 6]]


def test_reach_test_at_the_start_posture():
    """Target = start posture: zero activation barely moves the arm, reached at the first step."""
    res = run_episodes(const_policy(np.zeros(6)), np.array([Q0, Q0 + [0.3, 0.0]]), seed=0)
    assert res.reached.tolist() == [True, False]
    assert res.steps[0] == 1 and res.final_distance[0] <= 0.01
    assert res.J[0] == pytest.approx(TASK.beta)   # beta g(x_1) - alpha * 0
    assert res.steps[1] == 1000 and res.final_distance[1] > 0.01


def test_J_of_a_constant_command_by_hand():
    u = np.full(6, 0.1)
    res = run_episodes(const_policy(u), np.array([Q0 + [1.0, 1.0]]), horizon=50, noise_std=0.0)
    assert not res.reached[0] and res.steps[0] == 50
    expected = -TASK.alpha * 0.06 * np.sum(TASK.gamma ** np.arange(50))
    assert res.J[0] == pytest.approx(expected)


def test_J_of_recorded_trajectories_equals_discounted_return():
    q = grid_targets().q[::10]
    res = run_episodes(pd_policy, q, seed=4, record=True)
    effort = np.nan_to_num(np.sum(res.actions ** 2, axis=2))
    h = np.where(res.reached, res.steps - 1, -1)
    assert res.J == pytest.approx(discounted_return(effort, h), rel=1e-10)
    assert res.reached.any()
    # trajectories: NaN after the end, the end-effector within reach at the reaching step
    for b in np.flatnonzero(res.reached):
        n = res.steps[b]
        assert np.isnan(res.states[b, n + 1:]).all() and not np.isnan(res.states[b, n]).any()
        xy = plant.forward_kinematics(res.states[b, n, 2:4])
        assert np.linalg.norm(xy - plant.forward_kinematics(q[b])) <= 0.01


def test_same_seed_same_rollout_other_seed_other_rollout():
    q = grid_targets().q[[5, 60, 100]]
    a = run_episodes(pd_policy, q, seed=7, record=True)
    b = run_episodes(pd_policy, q, seed=7, record=True)
    c = run_episodes(pd_policy, q, seed=8, record=True)
    assert np.array_equal(a.J, b.J) and np.array_equal(a.states, b.states, equal_nan=True)
    assert not np.array_equal(a.J, c.J)


def test_batch_of_B_equals_B_single_runs():
    q = grid_targets().q[::7]
    keys = episode_keys(11, np.arange(len(q)) * 3 + 1)
    batch = run_episodes(pd_policy, q, keys=keys)
    for i in range(len(q)):
        one = run_episodes(lambda s, idx: pd_policy(s, idx + i), q[i:i + 1], keys=keys[i:i + 1])
        assert one.J[0] == pytest.approx(batch.J[i], rel=1e-12)
        assert one.steps[0] == batch.steps[i] and one.reached[0] == batch.reached[i]


def test_large_batch_threaded_kernel_equals_small_batches():
    q = np.tile(grid_targets().q, (18, 1))   # 2178 >= PARALLEL_MIN_BATCH: threads
    keys = episode_keys(2, np.arange(len(q)))
    big = run_episodes(pd_policy, q, keys=keys, horizon=60)
    small = [run_episodes(lambda s, idx, o=o: pd_policy(s, idx + o), q[o:o + 121],
                          keys=keys[o:o + 121], horizon=60) for o in range(0, len(q), 121)]
    assert np.concatenate([r.J for r in small]) == pytest.approx(big.J, rel=1e-11)


def test_arm_batch_finished_episodes_leave():
    env = ArmBatch(horizon=5)
    s = env.reset(np.array([Q0, Q0 + [0.5, 0.5]]), seed=0)
    assert s.shape == (2, 6) and env.active.tolist() == [0, 1]
    idx, fin = env.step(np.zeros((2, 6)))
    assert idx.tolist() == [0, 1] and fin.tolist() == [True, False]
    assert env.active.tolist() == [1] and env.states().shape == (1, 6)
    with pytest.raises(ValueError):
        env.step(np.zeros((2, 6)))
    with pytest.raises(ValueError):
        env.step(np.full((1, 6), np.nan))
    for _ in range(4):
        env.step(np.zeros((1, 6)))
    assert env.done and env.results().steps.tolist() == [1, 5]
    with pytest.raises(ValueError):
        ArmBatch(noise_std=-1)
    with pytest.raises(ValueError):
        ArmBatch(horizon=0)


def test_noise_independent_of_batching():
    ids = np.array([0, 5, 9, 123456])
    keys = episode_keys(3, ids)
    assert np.array_equal(keys[1:3], episode_keys(3, ids[1:3]))
    full = episode_noise(keys, 0, 20)
    assert np.array_equal(full[2:3], episode_noise(keys[2:3], 0, 20))
    assert np.array_equal(full[:, 10:], episode_noise(keys, 10, 10))
    assert len(set(episode_keys(3, np.arange(1000)).tolist())) == 1000
    assert not np.array_equal(episode_keys(3, ids), episode_keys(4, ids))
    z = episode_noise(episode_keys(0, np.arange(200)), 0, 100).ravel()
    assert abs(z.mean()) < 0.02 and abs(z.std() - 1) < 0.02
    assert abs(np.corrcoef(z[:-1], z[1:])[0, 1]) < 0.02
    with pytest.raises(ValueError):
        episode_keys(-1, [0])
    assert np.array_equal(gaussian_vector(5, 10), gaussian_vector(5, 10))


def test_batch_session_noise_ids_give_common_random_numbers():
    """Request rows (id, seed, q*, noise id): episodes sharing (seed, noise id) see the same
    noise whatever their ids; without the column the noise id is the episode id."""
    from arm_sim_node.sim_core import BatchSession, EpisodeConfig

    def play(req):
        sess = BatchSession(req, EpisodeConfig(horizon=200))
        while not sess.done:
            st = sess.states_table()
            u = pd_policy(st[:, 2:], np.zeros(len(st), dtype=int))
            sess.add_commands(np.column_stack([st[:, :2], u]))
            sess.step()
        return sess.result_table()

    q = grid_targets().q[40]
    five = play(np.array([[3, 7, *q, 11], [8, 7, *q, 11], [9, 7, *q, 12], [5, 7, *q, 3]]))
    # results in id order: 3 (noise id 11), 5 (3), 8 (11), 9 (12)
    assert five[0, 1] == five[2, 1] != five[3, 1]
    four = play(np.array([[3, 7, *q], [5, 7, *q]]))
    assert four[0, 1] == five[1, 1]  # id 3 without the column: noise id 3, as id 5 above
    with pytest.raises(ValueError, match='noise ids'):
        BatchSession(np.array([[0, 7, *q, -1]]), EpisodeConfig())
