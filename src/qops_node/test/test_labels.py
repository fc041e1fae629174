"""QOPS labels of visited states (DAgger): the core and the node's ~/label topics."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from std_msgs.msg import Float64MultiArray, String

from arm_sim_node import batch_protocol as bp
from arm_sim_node.plant import forward_kinematics
from qops_node import labels
from qops_node.params import settings_from
from qops_node.planner import plan

_spec = importlib.util.spec_from_file_location('qops_rosutil', Path(__file__).with_name('rosutil.py'))
rosutil = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rosutil)

FAST = dict(durations=[60, 90, 130], replan_durations=[20, 60, 120])
GOOD = np.array([[1.2, 1.4, 0.5, 0.59, 0.0, 0.0],        # from the start posture
                 [0.3, 2.0, 0.9, 1.1, 2.0, -1.5]])       # mid-movement
BAD = np.array([[1.2, np.nan, 0.5, 0.59, 0.0, 0.0],       # NaN
                [3.5, 1.0, 0.5, 0.59, 0.0, 0.0],          # q* outside the joint box
                [1.0, 1.0, -0.9, 0.59, 0.0, 0.0]])        # q outside the joint box


def test_labels_are_the_first_action_of_the_planners_plan():
    s = settings_from(FAST)
    lab = labels.plan_labels(GOOD, s)
    p = plan(forward_kinematics(GOOD[:, :2]), GOOD[:, 2:], s, durations=s.replan_durations)
    assert lab.ok.all() and lab.plans == 2 and lab.reasons == ['', '']
    np.testing.assert_array_equal(lab.actions, np.clip(p.U[:, 0], 0, 1))
    assert np.all((lab.actions >= 0) & (lab.actions <= 1))


def test_trajectory_labels_are_the_plans_steps_from_each_state():
    s = settings_from(FAST)
    lab = labels.plan_labels(np.vstack([GOOD, BAD[:1]]), s)
    S, A = labels.trajectory_labels(lab, np.vstack([GOOD, BAD[:1]]), stride=4)
    p = lab.plan_set
    n = p.reach_step + 1
    assert len(S) == sum(len(range(0, k, 4)) for k in n) and len(p) == 2
    np.testing.assert_allclose(S[0], GOOD[0])               # step 0: the state itself ...
    np.testing.assert_array_equal(A[0], lab.actions[0])     # ... and its label
    assert np.all(S[:, :2][:len(range(0, n[0], 4))] == GOOD[0, :2])   # q* of its row


def test_bad_states_are_refused_with_a_reason():
    s = settings_from(FAST)
    lab = labels.plan_labels(np.vstack([GOOD[:1], BAD]), s)
    assert lab.ok.tolist() == [True, False, False, False] and lab.plans == 1
    assert 'NaN' in lab.reasons[1] and 'target q*' in lab.reasons[2] and \
        'joint angles q' in lab.reasons[3]
    assert np.isnan(lab.actions[1:]).all() and np.isfinite(lab.actions[0]).all()
    # no duration reaches in one step: refused as unreachable from there
    one = labels.plan_labels(GOOD[:1], s, durations=(1,))
    assert not one.ok[0] and one.reasons[0].startswith('unreachable target from this state')
    for shape in ((3, 5), (0, 6), (2, 3, 6)):
        with pytest.raises(ValueError, match=r'\(B, 6\)'):
            labels.plan_labels(np.zeros(shape), s)


def test_labels_file_round_trip_and_refusal(tmp_path):
    f = labels.save_labels(tmp_path / 'l.npz', GOOD, np.full((2, 6), 0.5), {'round': 1})
    S, A = labels.load_labels(f)
    np.testing.assert_array_equal(S, GOOD)
    with pytest.raises(ValueError, match='in \\[0, 1\\]'):
        labels.save_labels(tmp_path / 'x.npz', GOOD, np.full((2, 6), 2.0))
    (tmp_path / 'junk.npz').write_bytes(b'not a zip')
    with pytest.raises(ValueError, match='not a readable labels file'):
        labels.load_labels(tmp_path / 'junk.npz')


@pytest.fixture
def ros():
    r = rosutil.Ros()
    yield r
    r.close()


def test_node_labels_a_batch_like_the_planner_and_refuses_bad_rows(ros):
    q = ros.qops(start_active=False, label_trajectory_stride=5, **FAST)
    cl = ros.client()
    results, status, traj = [], [], []
    cl.create_subscription(Float64MultiArray, 'qops/label/trajectories',
                           lambda m: traj.append(np.asarray(m.data).reshape(-1, 14)), 10)
    cl.create_subscription(Float64MultiArray, 'qops/label/result',
                           lambda m: results.append(np.asarray(m.data).reshape(-1, 9)), 10)
    cl.create_subscription(String, 'qops/label/status',
                           lambda m: status.append(json.loads(m.data)), 10)
    pub = cl.create_publisher(Float64MultiArray, 'qops/label/request', 10)
    assert ros.until(lambda: pub.get_subscription_count() > 0
                     and q.pub_label.get_subscription_count() > 0
                     and q.pub_label_status.get_subscription_count() > 0), "no discovery"
    # a malformed table (7 fields): refused with the reason, nothing labelled
    pub.publish(bp.to_msg(Float64MultiArray, np.zeros((2, 7))))
    assert ros.until(lambda: status, 10.0)
    assert 'expected 8 fields' in status[-1]['error'] and not results
    states = np.vstack([GOOD, BAD])
    table = np.column_stack([np.arange(5) + 10, np.arange(5), states])
    pub.publish(bp.to_msg(Float64MultiArray, table))
    assert ros.until(lambda: results and traj and len(status) == 2, 60.0), status
    res, st = results[-1], status[-1]
    np.testing.assert_array_equal(res[:, :2], table[:, :2])               # ids echoed
    assert res[:, 2].tolist() == [1, 1, 0, 0, 0]
    ref = labels.plan_labels(states, settings_from(FAST))                  # in process
    np.testing.assert_array_equal(res[:2, 3:], ref.actions[:2])
    assert np.isnan(res[2:, 3:]).all()
    assert (st['rows'], st['labelled'], st['plans'], st['first'], st['last']) == (5, 2, 2, 10, 14)
    assert [r['episode'] for r in st['refused']] == [12, 13, 14]
    assert [r['reason'] for r in st['refused']] == ref.reasons[2:]
    S, A = labels.trajectory_labels(ref, states, 5)
    np.testing.assert_array_equal(traj[-1][:, 2:8], S)
    np.testing.assert_array_equal(traj[-1][:, 8:], A)
    assert set(traj[-1][:, 0]) == {10, 11} and st['trajectory_rows'] == len(S)
    assert q.count['labelled_states'] == 2 and q.count['refused_states'] == 3
    assert q.count['label_rejected'] == 1
