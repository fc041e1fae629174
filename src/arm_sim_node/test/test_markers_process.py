"""arm/markers from arm_sim running in real time in its own process: nothing published
while nobody subscribes; then the end-effector marker of each message equals the forward
kinematics of the arm/joint_states message of the same step (same stamp), and the goal
marker sits on the goal."""
from __future__ import annotations

import json

import numpy as np
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from visualization_msgs.msg import MarkerArray

from arm_sim_node.markers import FRAME_ID, NAMESPACES
from arm_sim_node.plant import forward_kinematics

from .conftest import GOAL

NS = '/w8'


def test_markers_match_the_joint_state_of_their_step(start_node, ros):
    node = start_node('arm_sim_node', 'arm_sim', '--ros-args', '-r', f'__ns:={NS}',
                      '-p', 'markers_rate_hz:=50.0')
    cl = ros.client(ns=NS)
    assert ros.until(lambda: cl.srv['stats'].service_is_ready() and len(cl.states) > 50,
                     30.0), node.output()

    def stats():
        return json.loads(ros.call(cl.srv['stats']).message)
    ros.spin(0.5)
    assert stats()['marker_messages'] == 0          # nobody subscribed: nothing published
    cl.set_goal(*GOAL)
    assert ros.until(lambda: 'goal (' in node.output(), 10.0), node.output()
    assert ros.call(cl.srv['reset']).success

    got: list[MarkerArray] = []
    sub = cl.create_subscription(MarkerArray, 'arm/markers', got.append, 10)

    def stamp(h):
        return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec

    def pairs():
        q = {stamp(js.header): np.array(js.position) for js in cl.states}
        return [(m, q[stamp(m.markers[0].header)]) for m in got
                if stamp(m.markers[0].header) in q]
    assert ros.until(lambda: len(pairs()) >= 10, 20.0), (len(got), node.output())
    for m, q in pairs():
        d = {mm.ns: mm for mm in m.markers}
        assert list(d) == list(NAMESPACES)
        assert {mm.header.frame_id for mm in m.markers} == {FRAME_ID}
        assert len({stamp(mm.header) for mm in m.markers}) == 1
        hand = forward_kinematics(q)
        ee = d['end_effector'].pose.position
        assert abs(ee.x - hand[0]) <= 1e-9 and abs(ee.y - hand[1]) <= 1e-9 and ee.z == 0.0
        tip = d['links'].points[-1]
        assert abs(tip.x - hand[0]) <= 1e-9 and abs(tip.y - hand[1]) <= 1e-9
        g = d['goal'].pose.position
        assert d['goal'].action == 0 and (g.x, g.y) == GOAL
        assert d['goal'].scale.x == 0.02
    assert len({stamp(m.markers[0].header) for m in got}) > 5       # the arm moves on
    assert max(len(m.markers[3].points) for m in got) > 5           # the trail grows
    received = len(got)     # before the call: the call spins, and more may arrive in it
    assert stats()['marker_messages'] >= received

    def stops() -> bool:
        ros.spin(0.5)
        n = stats()['marker_messages']
        ros.spin(0.5)
        return stats()['marker_messages'] == n
    # markers_rate_hz 0: none; a bad value is refused; back on: they come again
    pc = cl.create_client(SetParameters, f'{NS}/arm_sim/set_parameters')

    def set_rate(v):
        req = SetParameters.Request(parameters=[Parameter('markers_rate_hz', value=v)
                                                .to_parameter_msg()])
        return ros.call(pc, req).results[0].successful
    assert set_rate(0.0) and stops()
    assert not set_rate(1000.0) and not set_rate(-1.0)
    n = len(got)
    assert set_rate(20.0) and ros.until(lambda: len(got) > n + 3, 10.0)
    # the subscriber gone, publishing stops (and its timer: nothing runs without one)
    cl.destroy_subscription(sub)
    assert stops()
    assert node.alive()
