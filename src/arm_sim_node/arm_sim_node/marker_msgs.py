"""A scene (markers.scene) as a visualization_msgs/MarkerArray: the one message builder of
the node's `arm/markers` and of the markers in qops_node's demonstration bags.

The builder keeps one Marker per namespace and refills it (stamp, pose, points), so a
30 Hz publisher makes no new Marker objects.
"""
from __future__ import annotations

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from visualization_msgs.msg import Marker, MarkerArray

from .markers import FRAME_ID, MarkerSpec


class MarkerArrayBuilder:
    """MarkerArray of a scene, stamped with a simulated time [ns], in frame `frame_id`."""

    def __init__(self, frame_id: str = FRAME_ID):
        self.frame_id = frame_id
        self._markers: dict[str, Marker] = {}
        self.msg = MarkerArray()

    def _marker(self, ns: str) -> Marker:
        m = self._markers.get(ns)
        if m is None:
            m = Marker(ns=ns, id=0)
            m.header.frame_id = self.frame_id
            m.pose.orientation.w = 1.0
            self._markers[ns] = m
        return m

    def build(self, specs: list[MarkerSpec], stamp_ns: int) -> MarkerArray:
        """The (reused) MarkerArray of `specs`, every header stamped stamp_ns."""
        stamp = Time(sec=int(stamp_ns) // 1_000_000_000, nanosec=int(stamp_ns) % 1_000_000_000)
        out = []
        for s in specs:
            m = self._marker(s.ns)
            m.header.stamp = stamp
            m.type, m.action = s.type, s.action
            p = m.pose.position
            p.x, p.y, p.z = s.position
            m.scale.x, m.scale.y, m.scale.z = (float(v) for v in s.scale)
            c = m.color
            c.r, c.g, c.b, c.a = (float(v) for v in s.color)
            m.points = [Point(x=x, y=y, z=z) for x, y, z in s.points.tolist()]
            out.append(m)
        self.msg.markers = out
        return self.msg
