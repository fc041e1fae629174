"""arm_sim as its own process (console script, namespaced): a lock-step episode driven by
a client in the test process, and the bad inputs of issue 2 (each rejected or clipped,
counted, and the node still serves)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rcl_interfaces.srv import SetParameters
from std_msgs.msg import Float64MultiArray

from arm_sim_node.episodes import run_episodes
from arm_sim_node.noise import episode_keys

NS = '/w7'


@pytest.fixture
def sim_process(start_node, ros):
    node = start_node('arm_sim_node', 'arm_sim', '--ros-args', '-r', f'__ns:={NS}',
                      '-p', 'mode:=lockstep', '-p', 'seed:=11', '-p', 'horizon:=600')
    cl = ros.client(ns=NS)
    assert ros.until(lambda: cl.srv['reset'].service_is_ready() and
                     cl.pub_u.get_subscription_count() > 0, 30.0), node.output()
    return node, cl


def stats(ros, cl) -> dict:
    return json.loads(ros.call(cl.srv['stats']).message)


def set_params(ros, cl, **kw):
    if not hasattr(cl, 'param_client'):
        cl.param_client = cl.create_client(SetParameters, f'{NS}/arm_sim/set_parameters')
    req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                            for k, v in kw.items()])
    return ros.call(cl.param_client, req).results


def test_lockstep_episode_across_processes(sim_process, ros, policy):
    node, cl = sim_process
    r = ros.call(cl.srv['reset'])
    assert not r.success and 'no goal' in json.loads(r.message)['error']   # no goal yet
    cl.set_goal(-0.059, 0.44)
    assert ros.until(lambda: 'goal (-0.0590, 0.4400)' in node.output(), 10.0), node.output()
    cl.armed = True
    r = ros.call(cl.srv['reset'])
    assert r.success and json.loads(r.message)['q_target'] == pytest.approx(cl.q_target.tolist())
    assert ros.until(lambda: cl.episodes, 60.0), node.output()
    cl.armed = False
    res = cl.episodes[0]
    ref = run_episodes(policy, cl.q_target[None], keys=episode_keys(11, [0]), horizon=600)
    assert res['steps'] == ref.steps[0] and res['J'] == pytest.approx(ref.J[0], rel=1e-12)
    last = ros.call(cl.srv['last_episode'])
    assert last.success and json.loads(last.message)['J'] == res['J']
    assert node.alive()


def test_bad_inputs_are_rejected_counted_and_the_node_keeps_serving(sim_process, ros):
    node, cl = sim_process
    cl.set_goal(-0.059, 0.44)
    assert ros.until(lambda: 'goal (' in node.output(), 10.0)
    assert ros.call(cl.srv['reset']).success
    n0 = stats(ros, cl)['steps']
    # commands: wrong length, NaN, inf -> rejected, no step; outside [0, 1] -> clipped, stepped
    cl.send([0.1] * 5)
    cl.send([0.1] * 7)
    cl.pub_u.publish(Float64MultiArray())
    cl.send([0.1, float('nan'), 0, 0, 0, 0])
    cl.send([0.1, float('inf'), 0, 0, 0, 0])
    assert ros.until(lambda: stats(ros, cl)['rejected_commands'] == 5, 10.0), node.output()
    assert stats(ros, cl)['steps'] == n0
    cl.send([1.5, -0.5, 0, 0, 0, 0])
    assert ros.until(lambda: stats(ros, cl)['steps'] == n0 + 1, 10.0)
    assert stats(ros, cl)['clipped_commands'] == 1
    out = node.output()
    assert 'needs 6 values, got 5' in out and 'NaN/inf' in out and 'clipped' in out
    # goals: unreachable, NaN, outside the joint box -> rejected, the old goal stays
    for k, goal in enumerate([(2.0, 0.0), (float('nan'), 0.3), (0.3, -0.5), (0.1, 0.3, float('inf'))]):
        cl.set_goal(*goal)   # the goal topic keeps the last goal only (depth 1): one at a time
        assert ros.until(lambda: stats(ros, cl)['rejected_goals'] == k + 1, 10.0), node.output()
    assert 'not reachable' in node.output() and 'must be finite' in node.output()
    r = ros.call(cl.srv['reset'])
    assert r.success and json.loads(r.message)['goal'] == pytest.approx([-0.059, 0.44])
    # parameters: wrong value, out of range, wrong type, unreachable goal pair -> refused
    for kw, why in [({'mode': 'fast'}, 'one of'), ({'noise_std': -0.1}, ''),
                    ({'horizon': 0}, ''), ({'rate_hz': 'x'}, ''), ({'seed': 1.5}, ''),
                    ({'goal_x': 3.0, 'goal_y': 3.0}, 'not reachable')]:
        results = set_params(ros, cl, **kw)
        assert not all(x.successful for x in results), kw
        assert why in ' '.join(x.reason for x in results), (kw, [x.reason for x in results])
    assert stats(ros, cl)['rejected_params'] >= 2
    assert all(x.successful for x in set_params(ros, cl, noise_std=0.05, horizon=200))
    # malformed batch message: counted, node alive and serving
    bad = Float64MultiArray(data=[1.0, 2.0, 3.0])
    cl.pub_bu.publish(bad)
    assert ros.until(lambda: stats(ros, cl)['batch_rejected_messages'] == 1, 10.0)
    r = json.loads(ros.call(cl.srv['reset']).message)
    assert r['noise_std'] == 0.05 and r['horizon'] == 200 and r['episode'] == 2
    assert node.alive()
    assert node.stop() == 0, node.output()   # clean exit on SIGINT


def test_bad_start_up_parameters_fall_back_to_defaults(start_node, ros):
    node = start_node('arm_sim_node', 'arm_sim', '--ros-args', '-r', '__ns:=/w8',
                      '-p', 'mode:=turbo', '-p', 'noise_std:=7.0', '-p', 'goal_x:=5.0',
                      '-p', 'goal_y:=5.0', '-p', 'watchdog_s:=0.0')
    cl = ros.client(ns='/w8')
    assert ros.until(lambda: cl.srv['stats'].service_is_ready(), 30.0), node.output()
    st = json.loads(ros.call(cl.srv['stats']).message)
    assert st['mode'] == 'realtime' and st['rejected_params'] == 3
    out = node.output()
    assert 'parameter mode' in out and 'parameter noise_std' in out and 'goal_x, goal_y' in out
    assert ros.until(lambda: len(cl.states) > 20, 10.0)   # runs in real time from start-up


def test_yaml_config_loads(start_node, ros):
    from tests.support import ROOT
    node = start_node('arm_sim_node', 'arm_sim', '--ros-args', '-r', '__ns:=/w9', '--params-file',
                      str(ROOT / 'ros_ws' / 'config' / 'arm_sim.yaml'), '-p', 'mode:=lockstep')
    cl = ros.client(ns='/w9')
    assert ros.until(lambda: cl.srv['reset'].service_is_ready(), 30.0), node.output()
    r = ros.call(cl.srv['reset'])   # the YAML's goal is the initial goal
    assert r.success, r.message
    info = json.loads(r.message)
    assert info['goal'] == pytest.approx([-0.059, 0.44]) and info['horizon'] == 1000
    st = json.loads(ros.call(cl.srv['stats']).message)
    assert st['mode'] == 'lockstep' and st['rejected_params'] == 0
