"""Marker geometry (markers.py, ROS-free) and its MarkerArray (marker_msgs.py)."""
from __future__ import annotations

import numpy as np
import pytest

from arm_sim_node import markers as mk
from arm_sim_node.plant import DEFAULT as P
from arm_sim_node.plant import forward_kinematics


def test_arm_points_by_hand_and_batched():
    pts = mk.arm_points(np.array([[0.0, 0.0], [np.pi / 2, np.pi / 2]]))
    assert pts.shape == (2, 3, 2)
    np.testing.assert_allclose(pts[0], [[0, 0], [0.30, 0], [0.65, 0]], atol=1e-15)
    np.testing.assert_allclose(pts[1], [[0, 0], [0, 0.30], [-0.35, 0.30]], atol=1e-15)
    q = np.random.default_rng(0).uniform(P.q_min, P.q_max, (50, 2))
    pts = mk.arm_points(q)
    assert np.array_equal(pts[:, 2], forward_kinematics(q))        # bit for bit
    np.testing.assert_allclose(np.linalg.norm(pts[:, 1] - pts[:, 0], axis=1), P.l1)
    np.testing.assert_allclose(np.linalg.norm(pts[:, 2] - pts[:, 1], axis=1), P.l2)
    assert mk.arm_points(q[0]).shape == (3, 2)


def test_trail_spacing_length_and_reset():
    tr = mk.Trail(length=4, spacing_ns=20_000_000)
    for k in range(10):                      # every 2 ms: one in ten is kept
        tr.add(k * 2_000_000, np.array([k, 0.0]))
    assert tr.points[:, 0].tolist() == [0.0]
    for k in range(10, 100):
        tr.add(k * 2_000_000, np.array([k, 0.0]))
    assert tr.points[:, 0].tolist() == [60.0, 70.0, 80.0, 90.0]   # the last four
    tr.add(0, np.array([-1.0, 0.0]))         # time went back: a new episode
    assert tr.points.tolist() == [[-1.0, 0.0]]
    assert mk.Trail().points.shape == (0, 2)


def test_scene_markers():
    q = np.array([0.7, 1.1])
    pts = mk.arm_points(q)
    trail = np.array([[0.1, 0.2], [0.2, 0.3]])
    sc = mk.scene(pts, np.array([0.05, 0.4]), trail)
    assert [s.ns for s in sc] == list(mk.NAMESPACES)
    d = {s.ns: s for s in sc}
    assert d['links'].type == mk.LINE_STRIP and d['links'].points[:, :2].tolist() == pts.tolist()
    assert d['joints'].type == mk.SPHERE_LIST and len(d['joints'].points) == 2
    assert d['end_effector'].position[:2] == tuple(forward_kinematics(q))
    assert d['trail'].points[:, :2].tolist() == [*trail.tolist(), pts[2].tolist()]
    assert d['goal'].position == (0.05, 0.4, 0.0) and d['goal'].action == mk.ADD
    assert d['goal'].scale == (0.02, 0.02, 0.02)          # 2 x the 1 cm reach radius
    assert all(s.points.shape[1] == 3 and not s.points[:, 2].any() for s in sc if len(s.points))
    # no goal: its marker is deleted; a trail of one point is still a line (two points)
    sc = mk.scene(pts, None, np.zeros((0, 2)))
    assert sc[-1].action == mk.DELETE
    assert sc[3].points.shape == (2, 3) and np.all(sc[3].points[:, :2] == pts[2])
    # the hand already last in the trail is not repeated
    assert len(mk.scene(pts, None, pts[2:3])[3].points) == 2


def test_sim_stamp():
    assert mk.sim_stamp_ns(0) == 0 and mk.sim_stamp_ns(1501) == 3_002_000_000


def test_marker_array_builder():
    pytest.importorskip('visualization_msgs')
    from visualization_msgs.msg import Marker

    from arm_sim_node.marker_msgs import MarkerArrayBuilder
    b = MarkerArrayBuilder()
    pts = mk.arm_points(np.array([0.5, 0.59]))
    msg = b.build(mk.scene(pts, np.array([0.0, 0.5]), np.zeros((0, 2))), 3_002_000_000)
    assert [m.ns for m in msg.markers] == list(mk.NAMESPACES)
    assert all(m.header.frame_id == 'arm_base' and m.header.stamp.sec == 3 and
               m.header.stamp.nanosec == 2_000_000 and m.pose.orientation.w == 1.0
               for m in msg.markers)
    assert msg.markers[0].type == Marker.LINE_STRIP and msg.markers[4].type == Marker.SPHERE
    assert msg.markers[1].type == Marker.SPHERE_LIST
    ee = msg.markers[2].pose.position
    assert (ee.x, ee.y) == tuple(pts[2])
    assert [(p.x, p.y) for p in msg.markers[0].points] == [tuple(p) for p in pts]
    # the goal removed: the same message object, the goal marker a DELETE
    msg2 = b.build(mk.scene(pts, None, np.zeros((0, 2))), 0)
    assert msg2 is msg and msg.markers[4].action == Marker.DELETE
