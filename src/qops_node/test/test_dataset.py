"""Demonstrations: schema round-trip, rejection of bad files, bag export."""
import json
import zipfile

import numpy as np
import pytest

from arm_sim_node.task import TASK, TargetSet
from arm_sim_node import task
from qops_node import dataset as dsm
from arm_sim_node.markers import FRAME_ID, NAMESPACES, TRAIL_LENGTH
from arm_sim_node.plant import forward_kinematics
from qops_node.bag import read_bag, write_bag
from qops_node.planner import PlannerSettings

FAST = PlannerSettings(durations=(60, 90, 130), replan_durations=(20, 60, 120))


@pytest.fixture(scope='module')
def demo():
    tt = task.test_targets()
    sel = np.array([60, 64, 5])
    return dsm.generate_demonstrations(TargetSet('test-subset', tt.q[sel], tt.xy[sel]),
                                       seed=11, settings=FAST)


def test_generated_dataset_is_consistent(demo):
    assert demo.n_episodes == 3 and demo.reached.all()
    assert demo.n_steps == demo.steps.sum()
    # per-step rewards discount back to the episode's J
    J = np.bincount(demo.episode, TASK.gamma ** demo.t * demo.rewards, minlength=3)
    np.testing.assert_allclose(J, demo.J, atol=1e-9)
    # states start at the start posture with the target in front
    first = demo.t == 0
    np.testing.assert_allclose(demo.states[first, 2:4], np.tile([0.5, 0.59], (3, 1)))
    np.testing.assert_allclose(demo.states[first, :2], demo.target_q)
    assert demo.metadata['seed'] == 11 and demo.metadata['target_set'] == 'test-subset'
    assert demo.metadata['planner']['durations'] == [60, 90, 130]


def test_round_trip(demo, tmp_path):
    p = dsm.save(tmp_path / 'd.npz', demo)
    back = dsm.load(p)
    for k in (*dsm.STEP_KEYS, *dsm.EPISODE_KEYS):
        np.testing.assert_array_equal(getattr(back, k), getattr(demo, k))
    assert back.metadata['noise_std'] == 0.02 and 'created_utc' in back.metadata
    with np.load(p, allow_pickle=False) as z:   # plain arrays only, no pickle
        assert int(z['schema_version']) == dsm.SCHEMA_VERSION


def test_take_repeats_and_reorders_episodes(demo, tmp_path):
    """take: episodes 2, 0, 2 (repeats allowed), renumbered; a valid file; bad indices refused."""
    sub = demo.take(np.array([2, 0, 2]))
    back = dsm.load(dsm.save(tmp_path / 'sub.npz', sub))     # validates the layout
    assert back.n_episodes == 3 and back.n_steps == demo.steps[[2, 0, 2]].sum()
    for new, old in enumerate([2, 0, 2]):
        mine, theirs = back.episode == new, demo.episode == old
        np.testing.assert_array_equal(back.states[mine], demo.states[theirs])
        np.testing.assert_array_equal(back.actions[mine], demo.actions[theirs])
        assert back.J[new] == demo.J[old] and np.array_equal(back.target_xy[new], demo.target_xy[old])
    with pytest.raises(ValueError, match='episodes must be in 0..2'):
        demo.take(np.array([3]))


def test_truncated_file_is_rejected(demo, tmp_path):
    p = dsm.save(tmp_path / 'd.npz', demo)
    raw = p.read_bytes()
    (tmp_path / 't.npz').write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match='truncated|corrupted|not a readable'):
        dsm.load(tmp_path / 't.npz')


def test_corrupted_and_foreign_files_are_rejected(demo, tmp_path):
    p = dsm.save(tmp_path / 'd.npz', demo)
    raw = bytearray(p.read_bytes())
    mid = len(raw) // 3
    raw[mid:mid + 64] = bytes(64)
    (tmp_path / 'c.npz').write_bytes(bytes(raw))
    with pytest.raises(ValueError):
        dsm.load(tmp_path / 'c.npz')
    np.savez(tmp_path / 'f.npz', x=np.arange(3))
    with pytest.raises(ValueError, match='foreign'):
        dsm.load(tmp_path / 'f.npz')
    (tmp_path / 'g.npz').write_text('not a zip at all')
    with pytest.raises(ValueError):
        dsm.load(tmp_path / 'g.npz')


def _rewrite(src, dst, **changes):
    with np.load(src, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    d.update(changes)
    np.savez(dst, **d)


def test_wrong_version_and_inconsistent_files_are_rejected(demo, tmp_path):
    p = dsm.save(tmp_path / 'd.npz', demo)
    _rewrite(p, tmp_path / 'v.npz', schema_version=np.array(99))
    with pytest.raises(ValueError, match='version 99'):
        dsm.load(tmp_path / 'v.npz')
    _rewrite(p, tmp_path / 's.npz', steps=demo.steps + 1)
    with pytest.raises(ValueError, match='steps'):
        dsm.load(tmp_path / 's.npz')
    bad = demo.actions.copy()
    bad[0, 0] = np.nan
    _rewrite(p, tmp_path / 'n.npz', actions=bad)
    with pytest.raises(ValueError, match='NaN'):
        dsm.load(tmp_path / 'n.npz')
    _rewrite(p, tmp_path / 'm.npz', metadata=np.array('{broken'))
    with pytest.raises(ValueError, match='JSON'):
        dsm.load(tmp_path / 'm.npz')
    with zipfile.ZipFile(tmp_path / 'k.npz', 'w') as z:   # missing arrays
        with z.open('schema.npy', 'w') as f:
            np.save(f, np.array(dsm.SCHEMA))
        with z.open('schema_version.npy', 'w') as f:
            np.save(f, np.array(dsm.SCHEMA_VERSION))
    with pytest.raises(ValueError, match='missing'):
        dsm.load(tmp_path / 'k.npz')


def test_bag_written_and_readable(demo, tmp_path):
    out = write_bag(tmp_path / 'bag', demo)
    assert (out / 'metadata.yaml').exists() and list(out.glob('*.mcap'))
    msgs = read_bag(out)
    assert len(msgs['/arm/goal']) == demo.n_episodes
    assert len(msgs['/arm/joint_states']) == demo.n_steps
    assert len(msgs['/arm/muscle_activation']) == demo.n_steps
    js = [m for _, m in msgs['/arm/joint_states']]
    np.testing.assert_allclose(np.array([m.position for m in js]), demo.states[:, 2:4])
    np.testing.assert_allclose(np.array([m.velocity for m in js]), demo.states[:, 4:6])
    ua = np.array([m.data for _, m in msgs['/arm/muscle_activation']])
    np.testing.assert_allclose(ua, demo.actions)
    g = msgs['/arm/goal'][1][1]
    assert (g.point.x, g.point.y) == pytest.approx(tuple(demo.target_xy[1]))
    stamps = np.array([t for t, _ in msgs['/arm/joint_states']])
    assert np.all(np.diff(stamps) > 0)
    assert 'transient_local' in (out / 'metadata.yaml').read_text()
    json.dumps(demo.metadata)


def test_bag_has_one_marker_array_per_recorded_state(demo, tmp_path):
    """The markers of the bag (read back with rosbags): one per joint state, same stamp,
    the end-effector at the forward kinematics of that state, the goal at the target."""
    msgs = read_bag(write_bag(tmp_path / 'bag', demo))
    js, mk = msgs['/arm/joint_states'], msgs['/arm/markers']
    assert len(mk) == demo.n_steps == len(js)
    assert [t for t, _ in mk] == [t for t, _ in js]
    for (_, j), (_, m) in zip(js, mk):
        assert m.markers[0].header.stamp == j.header.stamp
    by_ns = [{mm.ns: mm for mm in m.markers} for _, m in mk]
    assert all(set(d) == set(NAMESPACES) for d in by_ns)
    assert {mm.header.frame_id for _, m in mk for mm in m.markers} == {FRAME_ID}
    hand = np.array([[d['end_effector'].pose.position.x, d['end_effector'].pose.position.y]
                     for d in by_ns])
    np.testing.assert_allclose(hand, forward_kinematics(demo.states[:, 2:4]), rtol=0, atol=1e-12)
    goal = np.array([[d['goal'].pose.position.x, d['goal'].pose.position.y] for d in by_ns])
    np.testing.assert_array_equal(goal, demo.target_xy[demo.episode])
    assert by_ns[0]['goal'].scale.x == pytest.approx(2 * TASK.reach_radius)
    # the trail: within an episode it grows (20 ms spacing) up to its length, then slides
    first = np.flatnonzero(demo.t == 0)
    assert len(by_ns[first[1]]['trail'].points) == 2          # a new episode starts afresh
    assert max(len(d['trail'].points) for d in by_ns) <= TRAIL_LENGTH + 1


def test_repeats_execute_each_plan_under_independent_noise(demo):
    tt = task.test_targets()
    sel = np.array([60, 64, 5])
    rep = dsm.generate_demonstrations(TargetSet('test-subset', tt.q[sel], tt.xy[sel]),
                                      seed=11, settings=FAST, repeats=2)
    assert rep.n_episodes == 6 and rep.metadata['repeats'] == 2 and rep.reached.all()
    np.testing.assert_array_equal(rep.target_q, np.tile(demo.target_q, (2, 1)))
    # the first repeat is the plain dataset (same keys), the second differs by its noise
    first = rep.episode < 3
    np.testing.assert_allclose(rep.states[first], demo.states, atol=1e-12)
    np.testing.assert_allclose(rep.J[:3], demo.J, atol=1e-12)
    assert not np.allclose(rep.J[3:], rep.J[:3])
    with pytest.raises(ValueError, match='repeats'):
        dsm.generate_demonstrations(TargetSet('t', tt.q[:1], tt.xy[:1]), repeats=0)
