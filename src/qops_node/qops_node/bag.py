"""Export demonstrations as a ROS 2 bag (rosbag2, MCAP storage) through `rosbags`.

Topics (types of DESIGN.md section 2): /arm/goal (geometry_msgs/PointStamped, once per
episode, offered TRANSIENT_LOCAL), /arm/joint_states (sensor_msgs/JointState, the state
before every step), /arm/muscle_activation (std_msgs/Float64MultiArray,
every step), /arm/markers (visualization_msgs/MarkerArray, one per recorded state, stamped
like its joint state: the arm, a trail and the goal as arm_sim publishes them, built by
the same arm_sim_node.marker_msgs builder and serialised by rclpy). Episodes follow each
other on one simulated clock (dt per step, `gap_s` between episodes); message stamps and
bag timestamps are that clock.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from arm_sim_node.markers import FRAME_ID, Trail, arm_points, scene

from .dataset import Dataset

TOPICS = {'/arm/goal': 'geometry_msgs/msg/PointStamped',
          '/arm/joint_states': 'sensor_msgs/msg/JointState',
          '/arm/muscle_activation': 'std_msgs/msg/Float64MultiArray',
          '/arm/markers': 'visualization_msgs/msg/MarkerArray'}
JOINT_NAMES = ['shoulder', 'elbow']


def _qos(durability: QosDurability) -> Qos:
    """Reliable, keep-last-1 QoS profile with the given durability (bag metadata)."""
    inf = QosTime(sec=2147483647, nsec=4294967295)
    return Qos(history=QosHistory.KEEP_LAST, depth=1, reliability=QosReliability.RELIABLE,
               durability=durability, deadline=inf, lifespan=inf,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=inf,
               avoid_ros_namespace_conventions=False)


def write_bag(path: str | Path, ds: Dataset, dt: float = 0.002, gap_s: float = 0.5,
              frame_id: str = FRAME_ID) -> Path:
    """Write ds to a new MCAP bag directory `path` (must not exist); returns the path."""
    from rclpy.serialization import serialize_message   # the markers: rclpy messages

    from arm_sim_node.marker_msgs import MarkerArrayBuilder
    path = Path(path)
    markers = MarkerArrayBuilder(frame_id)
    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    Time, Header = T['builtin_interfaces/msg/Time'], T['std_msgs/msg/Header']
    Point, PointStamped = T['geometry_msgs/msg/Point'], T['geometry_msgs/msg/PointStamped']
    JointState = T['sensor_msgs/msg/JointState']
    F64, Layout = T['std_msgs/msg/Float64MultiArray'], T['std_msgs/msg/MultiArrayLayout']

    def header(ns: int):
        return Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000),
                      frame_id=frame_id)

    dt_ns, gap_ns = int(round(dt * 1e9)), int(round(gap_s * 1e9))
    starts = np.concatenate([[0], np.cumsum(ds.steps)[:-1]])
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = {name: w.add_connection(
            name, typ, typestore=ts,
            offered_qos_profiles=[_qos(QosDurability.TRANSIENT_LOCAL if name == '/arm/goal'
                                       else QosDurability.VOLATILE)])
            for name, typ in TOPICS.items()}
        t0 = 0
        for e in range(ds.n_episodes):
            rows = slice(starts[e], starts[e] + ds.steps[e])
            S, A = ds.states[rows], ds.actions[rows]
            gx, gy = ds.target_xy[e]
            w.write(conn['/arm/goal'], t0, ts.serialize_cdr(
                PointStamped(header=header(t0), point=Point(x=float(gx), y=float(gy), z=0.0)),
                TOPICS['/arm/goal']))
            n = len(S)  # the state before each step and the command of that step
            pts, trail = arm_points(S[:, 2:4]), Trail()
            for h in range(n):
                tn = t0 + h * dt_ns
                w.write(conn['/arm/joint_states'], tn, ts.serialize_cdr(
                    JointState(header=header(tn), name=JOINT_NAMES,
                               position=np.ascontiguousarray(S[h, 2:4]),
                               velocity=np.ascontiguousarray(S[h, 4:6]),
                               effort=np.zeros(0)), TOPICS['/arm/joint_states']))
                w.write(conn['/arm/muscle_activation'], tn, ts.serialize_cdr(
                    F64(layout=Layout(dim=[], data_offset=0),
                        data=np.ascontiguousarray(A[h])), TOPICS['/arm/muscle_activation']))
                trail.add(h * dt_ns, pts[h, 2])
                w.write(conn['/arm/markers'], tn, serialize_message(
                    markers.build(scene(pts[h], ds.target_xy[e], trail.points), tn)))
            t0 += n * dt_ns + gap_ns
    return path


def read_bag(path: str | Path) -> dict[str, list]:
    """Read back a bag written by write_bag: {topic: [(timestamp_ns, message), ...]}."""
    from rosbags.rosbag2 import Reader
    ts = get_typestore(Stores.ROS2_JAZZY)
    out: dict[str, list] = {}
    with Reader(Path(path)) as r:
        for c, t, raw in r.messages():
            out.setdefault(c.topic, []).append((t, ts.deserialize_cdr(raw, c.msgtype)))
    return out
