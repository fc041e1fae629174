"""arm_sim node and test controllers on one executor: episodes, batch mode, real time."""
from __future__ import annotations

import json
import time
from types import SimpleNamespace

import numpy as np
import pytest
from std_srvs.srv import SetBool

from arm_sim_node import batch_protocol as bp
from arm_sim_node.episodes import run_episodes
from arm_sim_node.noise import episode_keys
from arm_sim_node.task import test_targets as grid_targets
from std_msgs.msg import Float64MultiArray

GOAL = (-0.059, 0.44)


def stats(ros, cl) -> dict:
    return json.loads(ros.call(cl.srv['stats']).message)


def connect(ros, sim, cl) -> None:
    assert ros.until(lambda: sim.pub_js.get_subscription_count() > 0
                     and cl.pub_u.get_subscription_count() > 0
                     and cl.pub_bu.get_subscription_count() > 0), "no discovery"


def test_lockstep_episode_to_the_end_matches_run_episodes(ros, policy):
    from rosgraph_msgs.msg import Clock
    sim = ros.sim(mode='lockstep', seed=3, goal_x=GOAL[0], goal_y=GOAL[1])
    cl = ros.client()
    clock: list = []
    cl.create_subscription(Clock, 'clock', clock.append, 1000)
    connect(ros, sim, cl)
    assert ros.until(lambda: sim.pub_clock.get_subscription_count() > 0)
    ros.spin(0.2)
    cl.armed = True
    r = ros.call(cl.srv['reset'])
    info = json.loads(r.message)
    assert r.success and info['episode'] == 0 and info['seed'] == 3
    assert ros.until(lambda: cl.episodes, 30.0), "episode did not end"
    cl.armed = False
    res = cl.episodes[0]
    ref = run_episodes(policy, cl.q_target[None], keys=episode_keys(3, [0]))
    assert res['steps'] == ref.steps[0] and res['reached'] == bool(ref.reached[0])
    assert res['J'] == pytest.approx(ref.J[0], rel=1e-12)
    assert res['reached'] and res['final_distance'] <= 0.01
    # the states seen by the controller: start state at reset, then one per step, stamped in sim time
    st = [m for m in cl.states if m.header.stamp.sec or m.header.stamp.nanosec]
    assert len(st) >= res['steps']
    assert st[0].name == ['shoulder', 'elbow']
    assert np.diff([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in st]) == pytest.approx(0.002)
    # /clock (published while someone listens) is the states' sim time
    want = {(m.header.stamp.sec, m.header.stamp.nanosec) for m in st}
    assert ros.until(lambda: {(c.clock.sec, c.clock.nanosec) for c in clock} >= want, 5.0)
    last = json.loads(ros.call(cl.srv['last_episode']).message)
    assert last['J'] == res['J'] and last['episode'] == 0
    # a second episode uses the next noise key
    ros.spin(0.1)
    cl.episodes.clear()
    cl.armed = True
    assert json.loads(ros.call(cl.srv['reset']).message)['episode'] == 1
    assert ros.until(lambda: cl.episodes, 30.0)
    cl.armed = False
    ref1 = run_episodes(policy, cl.q_target[None], keys=episode_keys(3, [1]))
    assert cl.episodes[0]['J'] == pytest.approx(ref1.J[0], rel=1e-12)


def test_batch_mode_equals_run_episodes(ros, policy):
    """14 episodes, in messages of 5 rows (batch_message_rows): 3 state messages per step,
    each answered on its own, and 3 result messages."""
    sim = ros.sim(mode='lockstep', horizon=300, batch_message_rows=5)
    cl = ros.client()
    sizes: list[int] = []
    cl.create_subscription(Float64MultiArray, 'arm/batch/states',
                           lambda m: sizes.append(m.layout.dim[0].size), 1000)
    connect(ros, sim, cl)
    q = grid_targets().q[::9]
    ids = np.arange(len(q)) * 7 + 2
    seeds = np.where(np.arange(len(q)) % 2 == 0, 5, 9)
    req = np.column_stack([ids, seeds, q]).astype(float)[::-1]   # any row order
    cl.batch_policy = policy
    cl.pub_req.publish(bp.to_msg(Float64MultiArray, req))
    assert ros.until(lambda: sum(map(len, cl.batch_results)) == len(q), 60.0), \
        "batch did not finish"
    assert [len(r) for r in cl.batch_results] == [5, 5, 4] and sizes[:3] == [5, 5, 4]
    res = np.concatenate(cl.batch_results)
    assert res[:, 0].tolist() == sorted(ids.tolist())
    keys = np.array([episode_keys(int(s), [i])[0] for s, i in zip(seeds, ids)], dtype=np.uint64)
    ref = run_episodes(policy, q, keys=keys, horizon=300)
    assert res[:, 1] == pytest.approx(ref.J, rel=1e-12)
    assert res[:, 2].astype(bool).tolist() == ref.reached.tolist()
    assert res[:, 3].tolist() == ref.steps.tolist()
    assert res[:, 4] == pytest.approx(ref.final_distance)
    assert ros.until(lambda: any(e.get('batch') for e in cl.episodes), 5.0)
    summ = [e for e in cl.episodes if e.get('batch')][0]
    assert summ['episodes'] == len(q) and summ['steps_total'] == int(ref.steps.sum())
    assert stats(ros, cl)['batch_steps'] == int(ref.steps.max())


def test_batch_states_sent_again_when_no_command_comes(ros, policy):
    """A controller that missed the first states table (as one whose subscription had not
    matched yet) gets it again after batch_resend_s; the results are those of run_episodes."""
    sim = ros.sim(mode='lockstep', horizon=200, batch_resend_s=0.5)
    cl = ros.client()
    connect(ros, sim, cl)
    q = grid_targets().q[::30]
    ids = np.arange(len(q))
    cl.pub_req.publish(bp.to_msg(Float64MultiArray, np.column_stack([ids, ids * 0 + 4, q])))
    assert ros.until(lambda: stats(ros, cl)['batch_active'] == len(q), 5.0)  # nobody answers
    cl.batch_policy = policy
    assert ros.until(lambda: sum(map(len, cl.batch_results)) == len(q), 60.0), \
        "batch did not finish"
    st = stats(ros, cl)
    assert st['batch_resends'] >= 1 and st['batch_steps'] > 0
    res = np.concatenate(cl.batch_results)
    ref = run_episodes(policy, q, keys=np.array([episode_keys(4, [i])[0] for i in ids],
                                                dtype=np.uint64), horizon=200)
    assert res[:, 1] == pytest.approx(ref.J, rel=1e-12)


def test_batch_resends_back_off_to_at_most_max_backoff(ros, monkeypatch):
    """Unanswered states are sent again after 1, 2, 4, 8, 8, ... x batch_resend_s (the sim's
    clock stepped by hand): a controller that comes up late waits at most MAX_BACKOFF x it."""
    from arm_sim_node import batch_endpoint
    sim = ros.sim(mode='lockstep', batch_resend_s=1.0)
    cl = ros.client()
    connect(ros, sim, cl)
    q = grid_targets().q[:2]
    cl.pub_req.publish(bp.to_msg(Float64MultiArray, np.column_stack([[0, 1], [4, 4], q])))
    assert ros.until(lambda: sim.batch.active() == 2, 5.0)   # nobody answers
    t0 = now = sim.batch.t_progress
    monkeypatch.setattr(batch_endpoint, 'time', SimpleNamespace(
        monotonic=lambda: now, perf_counter=time.perf_counter))
    sent = []
    while now < t0 + 50.0:   # 50 s in steps of 0.25 s
        now += 0.25
        before = sim.count['batch_resends']
        sim.batch.check_stall()
        if sim.count['batch_resends'] > before:
            sent.append(now - t0)
    assert np.diff([0.0] + sent)[:7] == pytest.approx([1, 2, 4, 8, 8, 8, 8])
    assert batch_endpoint.MAX_BACKOFF == 8.0


def test_batch_bad_requests_and_stale_rows(ros, policy):
    sim = ros.sim(mode='lockstep', batch_resend_s=0.0)   # no resends: messages are counted
    cl = ros.client()
    connect(ros, sim, cl)
    q0 = grid_targets().q[60]
    bad = [np.array([[0, 1, 9.0, 0.0]]),                  # target outside the joint box
           np.array([[1, 1, *q0], [1, 2, *q0]]),           # duplicate ids
           np.array([[0, -3, *q0]]),                       # negative seed
           np.array([[0, 1, *q0, 0.0, 0.0]])]              # wrong number of fields
    for tab in bad:
        cl.pub_req.publish(bp.to_msg(Float64MultiArray, tab))
    nan = bp.to_msg(Float64MultiArray, np.array([[0.0, 1.0, *q0]]))
    nan.data[2] = float('nan')
    cl.pub_req.publish(nan)
    assert ros.until(lambda: stats(ros, cl)['batch_rejected_requests'] == 5, 5.0)
    assert not cl.batch_results and stats(ros, cl)['batch_active'] is None
    # a good batch: stale (wrong t) and unknown-id rows are ignored and do not step it
    got = []
    sim_sub = cl.create_subscription(Float64MultiArray, 'arm/batch/states', got.append, 10)
    ros.spin(0.3)
    cl.pub_req.publish(bp.to_msg(Float64MultiArray, np.array([[4, 1, *q0], [8, 1, *q0]])))
    assert ros.until(lambda: got, 5.0)
    cl.pub_req.publish(bp.to_msg(Float64MultiArray, np.array([[1, 1, *q0]])))   # busy
    cl.pub_bu.publish(bp.to_msg(Float64MultiArray, np.array([[4, 3, *[0.1] * 6], [5, 0, *[0.1] * 6]])))
    cl.pub_bu.publish(bp.to_msg(Float64MultiArray, np.array([[4, 0, *[2.0] * 6]])))  # clipped
    assert ros.until(lambda: stats(ros, cl)['batch_ignored_rows'] == 2, 5.0)
    st = stats(ros, cl)
    assert st['batch_rejected_requests'] == 6 and st['batch_clipped_rows'] == 1
    assert st['batch_steps'] == 0 and st['batch_active'] == 2 and len(got) == 1
    cl.pub_bu.publish(bp.to_msg(Float64MultiArray, np.array([[8, 0, *[0.0] * 6]])))
    assert ros.until(lambda: len(got) == 2, 5.0)
    tab = bp.from_msg(got[1], bp.STATE_FIELDS)
    assert tab[:, 0].tolist() == [4, 8] and tab[:, 1].tolist() == [1, 1]
    assert tab[0, 6] > tab[1, 6]   # episode 4 got full (clipped) activations: it moved differently
    r = ros.call(cl.srv['cancel_batch'])
    assert r.success and json.loads(r.message)['cancelled'] == 2
    cl.destroy_subscription(sim_sub)


def test_realtime_runs_from_start_up_pause_and_watchdog(ros):
    sim = ros.sim(watchdog_s=0.1)
    cl = ros.client()
    assert ros.until(lambda: len(cl.states) > 50, 10.0), "no real-time joint states"
    t0 = stats(ros, cl)['sim_time']
    ros.spin(0.5)
    st = stats(ros, cl)
    assert st['mode'] == 'realtime' and st['sim_time'] - t0 > 0.25   # ~0.5 s of sim time
    assert st['realtime']['window'] > 100
    # commands are held; the watchdog zeroes them once after 0.1 s of silence
    cl.send([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    ros.spin(0.5)
    assert stats(ros, cl)['watchdog_trips'] == 1
    assert not np.any(sim.u_hold)
    ros.spin(0.3)
    assert stats(ros, cl)['watchdog_trips'] == 1          # logged once
    cl.send([0.2] * 6)
    assert ros.until(lambda: sim.u_hold.tolist() == [0.2] * 6, 5.0)
    # pause / resume
    assert ros.call(cl.srv['run'], SetBool.Request(data=False)).success
    ros.spin(0.1)
    t1 = stats(ros, cl)['sim_time']
    ros.spin(0.3)
    assert stats(ros, cl)['sim_time'] == t1
    assert ros.call(cl.srv['run'], SetBool.Request(data=True)).success
    ros.spin(0.3)
    assert stats(ros, cl)['sim_time'] > t1
    # switch to lock-step at run time: the loop stops, each command is one step
    from rclpy.parameter import Parameter
    assert sim.set_parameters([Parameter('mode', value='lockstep')])[0].successful
    # the states history is set at start-up only (read-only): a later set is refused
    depth = sim.get_parameter('batch_states_depth').value
    res = sim.set_parameters([Parameter('batch_states_depth', value=depth + 1)])[0]
    assert not res.successful and 'read-only' in res.reason
    assert sim.get_parameter('batch_states_depth').value == depth == sim.p['batch_states_depth']
    ros.spin(0.1)
    n0 = stats(ros, cl)['steps']
    for _ in range(5):
        cl.send([0.1] * 6)
    assert ros.until(lambda: stats(ros, cl)['steps'] == n0 + 5, 5.0)
    ros.spin(0.2)
    assert stats(ros, cl)['steps'] == n0 + 5
