"""qops node + arm_sim node in one process (multi-threaded executor)."""
from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path

import numpy as np
import pytest
from std_msgs.msg import Float64MultiArray

from arm_sim_node import batch_protocol as bp
from arm_sim_node.noise import episode_keys
from arm_sim_node.task import TargetSet, targets_from_xy
from arm_sim_node.task import test_targets as grid_targets
from qops_node import dataset as dsm
from qops_node.execute import execute
from qops_node.params import settings_from
from qops_node.planner import load_plans, plan
from tests.support import fifo_threads

_spec = importlib.util.spec_from_file_location('qops_rosutil', Path(__file__).with_name('rosutil.py'))
rosutil = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rosutil)

GOAL = (-0.059, 0.44)
FAST = dict(durations=[60, 90, 130, 175], replan_durations=[20, 60, 120])


@pytest.fixture
def ros():
    r = rosutil.Ros()
    yield r
    r.close()


def connect(ros, sim, q, cl):
    assert ros.until(lambda: q.pub_u.get_subscription_count() > 0
                     and sim.pub_js.get_subscription_count() > 0
                     and q.pub_bu.get_subscription_count() > 0
                     and sim.pub_ep.get_subscription_count() > 0   # (one volatile summary)
                     and cl.pub_goal.get_subscription_count() >= 2), "no discovery"


def test_lockstep_single_episode_reaches_like_the_core(ros):
    sim = ros.sim(mode='lockstep', seed=3)
    q = ros.qops(**FAST)
    cl = ros.client()
    connect(ros, sim, q, cl)
    cl.set_goal(*GOAL)
    assert ros.until(lambda: q.arm.goal_xy is not None and sim.arm.goal_q is not None)
    r = cl.call('reset')
    assert r.success, r.message
    assert ros.until(lambda: cl.episodes, 30.0), "episode did not end"
    res = cl.episodes[0]
    assert res['reached'] and res['final_distance'] <= 0.01
    # the same plan executed by the ROS-free core on the same noise gives the same J
    ts = targets_from_xy([GOAL])
    s = settings_from(FAST)
    core, _ = execute(plan(ts.xy, settings=s), ts.q, keys=episode_keys(3, [0]), settings=s)
    assert res['steps'] == core.steps[0]
    assert res['J'] == pytest.approx(core.J[0], abs=1e-9)
    st = json.loads(cl.call('stats').message)
    assert st['reached'] and st['commands'] == res['steps']
    assert 0 < st['step_ms']['p99'] < float('inf')   # measured (its speed: make bench)
    # inactive: a new episode gets no commands from qops
    assert cl.set_active(False).success
    n = cl.commands
    assert cl.call('reset').success
    assert not ros.until(lambda: cl.commands > n, 0.5)
    assert cl.set_active(True).success   # active again: it drives the new episode
    assert ros.until(lambda: len(cl.episodes) >= 2, 30.0)
    assert cl.episodes[1]['reached']
    # spun by the test's executor, the node leaves that executor's threads' scheduling alone
    assert fifo_threads(os.getpgid(0)) == [] and st['rt_priority'] == 10


def test_batch_request_is_answered_from_plans(ros):
    sim = ros.sim(mode='lockstep', horizon=600)
    q = ros.qops(horizon=600, **FAST)
    cl = ros.client()
    connect(ros, sim, q, cl)
    assert ros.until(lambda: cl.pub_req.get_subscription_count() >= 2)
    tq = grid_targets().q[[60, 64, 50]]
    ids = np.array([7, 3, 12])
    req = np.column_stack([ids, [5, 5, 5], tq]).astype(float)
    cl.pub_req.publish(bp.to_msg(Float64MultiArray, req))
    assert ros.until(lambda: cl.batch_results, 60.0), "batch did not finish"
    res = cl.batch_results[0]
    assert res[:, 0].tolist() == [3, 7, 12]
    assert res[:, 2].all(), res
    order = np.argsort(ids)
    s = settings_from(FAST)
    xy = grid_targets().xy[[60, 64, 50]]
    core, _ = execute(plan(xy, settings=s), tq, keys=episode_keys(5, ids), settings=s, horizon=600)
    np.testing.assert_allclose(res[:, 1], core.J[order], atol=1e-9)


def test_plan_targets_and_record_demonstrations(ros, tmp_path):
    sim = ros.sim(mode='lockstep')
    xy = grid_targets().xy[[60, 5]]
    q = ros.qops(target_set='custom', targets_xy=[float(v) for v in xy.ravel()],
                 plans_file=str(tmp_path / 'plans.npz'), dataset_file=str(tmp_path / 'demo.npz'),
                 bag_dir=str(tmp_path / 'bag'), record_seed=4, record_repeats=2, **FAST)
    cl = ros.client()
    connect(ros, sim, q, cl)
    r = cl.call('plan_targets')
    info = json.loads(r.message)
    assert r.success and info['targets'] == 2 and info['reached'] == 2, info
    P = load_plans(tmp_path / 'plans.npz')
    np.testing.assert_allclose(P.targets_xy, xy)
    assert P.reached.all() and P.U.shape[2] == 6
    r = cl.call('record_demonstrations', timeout=60.0, idempotent=False)
    info = json.loads(r.message)
    assert r.success, info
    assert info['episodes'] == 4 and info['reached'] == 1.0 and Path(info['bag']).is_dir()
    ds = dsm.load(tmp_path / 'demo.npz')
    # the ROS recording (2 repeats per target) equals the in-process generation
    ref = dsm.generate_demonstrations(TargetSet('custom', targets_from_xy(xy).q, xy), seed=4,
                                      settings=settings_from(FAST), repeats=2)
    np.testing.assert_allclose(ds.J, ref.J, atol=1e-9)
    np.testing.assert_array_equal(ds.steps, ref.steps)
    np.testing.assert_allclose(ds.states, ref.states, atol=1e-9)
    np.testing.assert_allclose(ds.actions, ref.actions, atol=1e-9)
    assert ds.metadata['seed'] == 4 and ds.metadata['repeats'] == 2
    np.testing.assert_allclose(ds.target_xy, np.tile(xy, (2, 1)))


def test_bad_inputs_are_rejected_and_counted(ros):
    q = ros.qops()
    from rclpy.parameter import Parameter
    res = q.set_parameters([Parameter('durations', value=[0, 10])])
    assert not res[0].successful and 'durations' in res[0].reason
    res = q.set_parameters([Parameter('aim_radius', value=0.5)])   # refused by the descriptor range
    assert not res[0].successful and q.settings.aim_radius < 0.01
    res = q.set_parameters([Parameter('targets_xy', value=[0.1, 0.2, 0.3])])
    assert not res[0].successful
    assert q.set_parameters([Parameter('w_pos', value=2e5)])[0].successful
    assert q.settings.w_pos == 2e5
    cl = ros.client()
    assert ros.until(lambda: cl.pub_goal.get_subscription_count() >= 1)
    cl.set_goal(5.0, 5.0)   # unreachable
    assert ros.until(lambda: q.count['rejected_goals'] == 1)
    bad = Float64MultiArray(data=[1.0, 2.0, 3.0])
    cl.pub_req.publish(bad)
    assert ros.until(lambda: q.count['batch_rejected'] == 1)
    assert q.count['rejected_params'] == 2
