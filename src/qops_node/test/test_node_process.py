"""qops and arm_sim as separate processes (ros2 run), driven over topics and services."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from qops_node import dataset as dsm
from tests.support import fifo_threads

_spec = importlib.util.spec_from_file_location('qops_rosutil', Path(__file__).with_name('rosutil.py'))
rosutil = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rosutil)

GOAL = (0.1, 0.35)
FAST = ['-p', 'durations:=[60, 90, 130, 175]', '-p', 'replan_durations:=[20, 60, 120]']


@pytest.fixture
def ros():
    r = rosutil.Ros()
    yield r
    r.close()


def _drive_one_episode(ros, sim, qops, mode, attempts=1):
    cl = ros.client()
    assert cl.srv['reset'].wait_for_service(timeout_sec=20.0), sim.output()
    assert cl.srv['stats'].wait_for_service(timeout_sec=20.0), qops.output()
    assert ros.until(lambda: cl.pub_goal.get_subscription_count() >= 2, 20.0)
    stats = lambda: json.loads(cl.call('stats').message)  # noqa: E731
    assert ros.until(lambda: 'ready' in qops.output().split('kernels')[-1], 20.0), qops.output()
    if mode == 'realtime':   # the arm runs (steadily): qops sees it move without commanding it
        assert ros.until(lambda: stats()['free_running_sim'] and stats()['states'] > 500,
                         20.0), qops.output()
    cl.set_goal(*GOAL)
    # the goal's plan from the start posture is ready: an episode starts without delay
    assert ros.until(lambda: stats()['start_plan_ready'], 10.0)
    for _ in range(attempts):
        n = len(cl.episodes)
        answers = []   # the sim may get the latched goal a moment after qops: "no goal" then
        assert ros.until(lambda: answers.append(cl.call('reset')) or answers[-1].success,
                         10.0), answers[-1].message
        assert ros.until(lambda: len(cl.episodes) > n, 30.0), qops.output() + sim.output()
        if cl.episodes[-1]['reached']:
            break
    return cl, cl.episodes[-1]


@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
def test_processes_reach_the_goal(ros, start_node, mode):
    sim = start_node('arm_sim_node', 'arm_sim', '--ros-args', '-p', f'mode:={mode}', '-p', 'seed:=2')
    qops = start_node('qops_node', 'qops', '--ros-args', *FAST)
    # real time on a shared 2-core machine can starve a step loop: one more episode allowed
    cl, res = _drive_one_episode(ros, sim, qops, mode, attempts=2 if mode == 'realtime' else 1)
    assert res['reached'] and res['final_distance'] <= 0.01, res
    # real time: the plan made in advance runs from the reset on, but J depends on how much
    # CPU the 500 Hz loops get on a shared machine (31..33 when they get enough, far less
    # at load 10 on 2 cores): reaching is required, the score only in lock-step
    if mode == 'lockstep':
        assert res['J'] > 20, (res, qops.output(), sim.output())
    st = json.loads(cl.call('stats').message)
    assert st['plan_failures'] == 0
    assert st['rt_priority'] == 10
    if st['priority_error'] is None:   # permitted: the executor thread alone is SCHED_FIFO
        assert fifo_threads(qops.proc.pid) == ['qops'], fifo_threads(qops.proc.pid)
        if mode == 'lockstep':   # ... and only while the controller is active
            assert cl.set_active(False).success
            assert fifo_threads(qops.proc.pid) == []
            assert cl.set_active(True).success
            assert fifo_threads(qops.proc.pid) == ['qops']
    if mode == 'lockstep':   # every step is one of our commands
        assert st['commands'] >= res['steps'] and not st['free_running_sim']
    else:   # 500 Hz states: under load some are skipped (newest-only), the arm holds the command
        assert st['commands'] >= 1 and st['free_running_sim']
    assert sim.alive() and qops.alive()


def test_record_demonstrations_across_processes(ros, start_node, tmp_path):
    sim = start_node('arm_sim_node', 'arm_sim', '--ros-args', '-p', 'mode:=lockstep')
    out = tmp_path / 'demo.npz'
    qops = start_node('qops_node', 'qops', '--ros-args', *FAST, '-p', 'target_set:=custom',
                      '-p', 'targets_xy:=[0.1, 0.35, -0.1, 0.45, 0.0, 0.5]',
                      '-p', f'dataset_file:={out}', '-p', 'record_seed:=1')
    cl = ros.client()
    assert cl.srv['record_demonstrations'].wait_for_service(timeout_sec=20.0), qops.output()
    assert cl.srv['reset'].wait_for_service(timeout_sec=20.0), sim.output()
    r = cl.call('record_demonstrations', timeout=60.0, idempotent=False)
    info = json.loads(r.message)
    assert r.success, (info, qops.output())
    ds = dsm.load(out)
    assert ds.n_episodes == 3 and ds.reached.all() and ds.metadata['seed'] == 1
    assert info['mean'] == pytest.approx(ds.J.mean())
    assert 'recording' in qops.output()
