"""ROS-free node logic: single-arm controller and batch recorder."""
import numpy as np

from arm_sim_node.plant import start_state
from arm_sim_node.task import TargetSet
from arm_sim_node.task import test_targets as grid_targets
from qops_node.controller import ArmController, BatchController, Recorder
from qops_node.planner import PlannerSettings, plan

FAST = PlannerSettings(durations=(60, 90, 130), replan_durations=(20, 60, 120))
GOAL = np.array([0.1, 0.35])
DT = 0.002


def _plans():
    return plan(np.repeat(GOAL[None], 1, 0), start_state(1), FAST)


def test_arm_controller_follows_plan_then_idles_at_goal():
    c = ArmController()
    x = start_state(1)[0]
    assert c.update(x, 0.0) == (None, None)          # no goal yet
    c.set_goal(*GOAL)
    u, why = c.update(x, 0.0)
    assert u is None and why == 'new goal or reset'
    p = _plans()
    c.set_plan(p, 0.0)
    u, why = c.update(x, 0.0)
    np.testing.assert_allclose(u, p.U[0, 0])          # on the reference: feed-forward
    assert why is None
    X = p.X[0]
    h = int(p.reach_step[0]) + 1
    u, why = c.update(X[h], h * DT)                  # within 1 cm: reached, silent
    assert u is None and c.reached


def test_reset_installs_the_start_plan_and_stale_plans_are_refused():
    c = ArmController()
    c.set_goal(*GOAL)
    p = _plans()
    c.set_start_plan(p, c.goal_epoch)
    c.set_plan(p, 0.0)
    far = np.array([2.0, 0.3, 0.0, 0.0])
    c.plan = None
    c.update(far, 1.0)
    e = c.epoch
    u, why = c.update(start_state(1)[0], 1.002)       # the arm was reset
    assert c.epoch == e + 1 and c.plan is p and why is None and u is not None
    c.set_goal(0.0, 0.5)                              # a new goal makes the start plan stale
    c.set_start_plan(p, c.goal_epoch - 1)
    assert c.start_plan is None


def test_far_off_plan_relaxes_and_asks_for_a_new_plan():
    c = ArmController(replan_deviation=0.2)
    c.set_goal(*GOAL)
    p = _plans()
    c.set_plan(p, 0.0)
    x = p.X[0, 10].copy()
    x[0] += 0.5
    u, why = c.update(x, 10 * DT)
    assert np.all(u == 0) and 'deviation' in why
    u, why = c.update(p.X[0, int(p.N[0])] + [0.05, 0, 0, 0], (int(p.N[0]) + 3) * DT)
    assert why == 'plan ended before reaching' and u is not None


def test_pending_plan_takes_over_at_its_start_time():
    c = ArmController()
    c.set_goal(*GOAL)
    p1, p2 = _plans(), _plans()
    c.set_plan(p1, 0.0)
    c.update(p1.X[0, 0], 0.0)
    c.set_plan(p2, 0.1)                               # made ahead for t = 0.1 s
    assert c.plan is p1 and c.next is not None
    c.update(p1.X[0, 25], 25 * DT)
    assert c.plan is p1
    c.update(p1.X[0, 50], 50 * DT)
    assert c.plan is p2 and c.t0 == 0.1


def test_batch_controller_and_recorder_round_trip():
    tt = grid_targets()
    sel = [60, 64]
    P = plan(tt.xy[sel], settings=FAST)
    bc = BatchController(FAST, horizon=400)
    ids = np.array([9, 4])
    bc.add(ids, P)
    assert not bc.unknown(ids).any() and bc.unknown(np.array([5])).all()
    x0 = start_state(2)
    tab = np.column_stack([[4, 9], [0, 0], tt.q[sel][::-1], x0])
    cmd = bc.command(tab)
    assert cmd[:, 0].tolist() == [4, 9]
    np.testing.assert_allclose(cmd[:, 2:], P.U[[1, 0], 0])
    rec = Recorder(TargetSet('t', tt.q[sel], tt.xy[sel]), 0, {}, horizon=400)
    rec.add_step(np.column_stack([[0, 1], [0, 0], tt.q[sel], x0]),
                 np.column_stack([[0, 1], [0, 0], cmd[::-1, 2:]]))
    rec.add_result(np.array([[0, 1.0, 0, 1, 0.2], [1, 1.0, 0, 1, 0.2]]))
    ds = rec.dataset()
    assert ds.n_steps == 2 and ds.n_episodes == 2
    bc.forget(ids)
    assert bc.unknown(ids).all() and bc.groups == []
