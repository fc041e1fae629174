"""What the arm looks like: the marker geometry of one state, ROS-free.

`arm_points` maps joint angles to the drawn points (shoulder, elbow, end-effector) with
plant.forward_kinematics; `Trail` keeps the recent end-effector positions at a fixed
spacing in simulated time; `scene` lists the markers of one state as plain `MarkerSpec`
records. Everything lies in the plane z = 0 of the frame FRAME_ID (the arm's base, x
right, y up, metres). marker_msgs.MarkerArrayBuilder turns a scene into a
visualization_msgs/MarkerArray (the node's `arm/markers`, the demonstration bags);
ceps_node.reaches draws the same points in the experiment's GIF.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from .plant import DEFAULT, ArmParams, forward_kinematics
from .task import TASK

FRAME_ID = 'arm_base'
"""Frame of every marker (and of arm/joint_states): the shoulder at the origin."""
SPHERE, LINE_STRIP, SPHERE_LIST = 2, 4, 7
"""visualization_msgs/Marker types used here."""
ADD, DELETE = 0, 2
"""visualization_msgs/Marker actions."""
NAMESPACES = ('links', 'joints', 'end_effector', 'trail', 'goal')
"""Marker namespaces, in the order of a scene (each marker has id 0 in its namespace)."""
TRAIL_LENGTH = 25
TRAIL_SPACING_NS = 20_000_000
"""The trail: the last 25 end-effector positions at least 20 ms of simulated time apart
(0.5 s of path)."""
GOAL_DIAMETER = 2 * TASK.reach_radius
"""The goal sphere: diameter twice the reach radius (a hand inside it has reached)."""

LINK_WIDTH, JOINT_DIAMETER, HAND_DIAMETER, TRAIL_WIDTH = 0.015, 0.03, 0.012, 0.004
COLORS = {'links': (0.25, 0.25, 0.3, 1.0), 'joints': (0.1, 0.1, 0.1, 1.0),
          'end_effector': (1.0, 0.75, 0.0, 1.0), 'trail': (0.1, 0.45, 0.9, 0.8),
          'goal': (0.1, 0.75, 0.2, 0.5)}
"""RGBA in [0, 1] per namespace."""


@dataclass(frozen=True)
class MarkerSpec:
    """One marker, ROS-free: namespace, type, action, pose position (3,) [m], points
    (n, 3) [m] (line strips and sphere lists), scale (3,) [m], colour RGBA (4,)."""

    ns: str
    type: int
    position: tuple
    points: np.ndarray
    scale: tuple
    color: tuple
    action: int = ADD


def arm_points(q: np.ndarray, params: ArmParams = DEFAULT) -> np.ndarray:
    """Drawn points [m] of joint angles q (..., 2) [rad] -> (..., 3, 2): shoulder (the
    origin), elbow, end-effector (plant.forward_kinematics, bit for bit)."""
    q = np.asarray(q, dtype=float)
    out = np.zeros(q.shape[:-1] + (3, 2))
    out[..., 1, 0] = params.l1 * np.cos(q[..., 0])
    out[..., 1, 1] = params.l1 * np.sin(q[..., 0])
    out[..., 2, :] = forward_kinematics(q, params)
    return out


class Trail:
    """The last `length` end-effector positions, at least `spacing_ns` of simulated time
    apart (a time before the last one clears it: a new episode or clock)."""

    def __init__(self, length: int = TRAIL_LENGTH, spacing_ns: int = TRAIL_SPACING_NS):
        self.spacing_ns = int(spacing_ns)
        self._pts: deque = deque(maxlen=int(length))
        self._last_ns: int | None = None

    def clear(self) -> None:
        self._pts.clear()
        self._last_ns = None

    def add(self, t_ns: int, xy: np.ndarray) -> None:
        """Offer the end-effector position xy (2,) [m] at simulated time t_ns."""
        if self._last_ns is not None and t_ns < self._last_ns:
            self.clear()
        if self._last_ns is None or t_ns - self._last_ns >= self.spacing_ns:
            self._pts.append((float(xy[0]), float(xy[1])))
            self._last_ns = int(t_ns)

    @property
    def points(self) -> np.ndarray:
        """(k, 2) [m], oldest first."""
        return np.array(self._pts, dtype=float).reshape(-1, 2)


def _xyz(p: np.ndarray) -> np.ndarray:
    return np.column_stack([p, np.zeros(len(p))])


def scene(points: np.ndarray, goal_xy: np.ndarray | None, trail_xy: np.ndarray) -> list[MarkerSpec]:
    """The markers of one state: arm points (3, 2) from arm_points, goal (2,) [m] or None
    (its marker is then a DELETE), trail (k, 2) [m] (the current end-effector position is
    appended). One MarkerSpec per NAMESPACES entry, in that order."""
    pts = np.asarray(points, dtype=float)
    hand = pts[2]
    trail = np.asarray(trail_xy, dtype=float).reshape(-1, 2)
    if not len(trail) or np.any(trail[-1] != hand):
        trail = np.vstack([trail, hand])
    if len(trail) < 2:                      # a line strip needs two points
        trail = np.vstack([trail, trail])
    none = np.zeros((0, 3))
    goal_pos = (0.0, 0.0, 0.0) if goal_xy is None else (float(goal_xy[0]), float(goal_xy[1]), 0.0)
    return [
        MarkerSpec('links', LINE_STRIP, (0.0, 0.0, 0.0), _xyz(pts), (LINK_WIDTH, 0.0, 0.0),
                   COLORS['links']),
        MarkerSpec('joints', SPHERE_LIST, (0.0, 0.0, 0.0), _xyz(pts[:2]), (JOINT_DIAMETER,) * 3,
                   COLORS['joints']),
        MarkerSpec('end_effector', SPHERE, (float(hand[0]), float(hand[1]), 0.0), none,
                   (HAND_DIAMETER,) * 3, COLORS['end_effector']),
        MarkerSpec('trail', LINE_STRIP, (0.0, 0.0, 0.0), _xyz(trail), (TRAIL_WIDTH, 0.0, 0.0),
                   COLORS['trail']),
        MarkerSpec('goal', SPHERE, goal_pos, none, (GOAL_DIAMETER,) * 3, COLORS['goal'],
                   ADD if goal_xy is not None else DELETE),
    ]


def sim_stamp_ns(steps: int, params: ArmParams = DEFAULT) -> int:
    """Simulated time [ns] after `steps` plant steps (exact integer, as arm/joint_states)."""
    return int(steps) * int(round(params.dt * 1e9))
