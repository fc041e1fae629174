"""`arm/markers` of the live arm (rclpy, thin): while someone subscribes, a timer at
`markers_rate_hz` in the node's executor reads the arm's state under the node's lock and
publishes markers.scene of it, stamped with the simulated time of that step (the stamp of
the arm/joint_states message of the same step). Batch episodes publish none.

The timer exists only while the publisher has subscribers (its `matched` event starts and
stops it): even an idle 30 Hz timer costs the real-time loop (each executor wake-up holds
the GIL; measured: p99 lateness 0.04-0.11 ms without it, 0.54-0.58 ms with it, under load).
"""
from __future__ import annotations

from rclpy.event_handler import PublisherEventCallbacks
from visualization_msgs.msg import MarkerArray

from .marker_msgs import MarkerArrayBuilder
from .markers import Trail, arm_points, scene, sim_stamp_ns


class MarkerPublisher:
    """Publishes the markers of `node.arm` (an ArmSim); counts them in node.count."""

    def __init__(self, node, rate_hz: float):
        self.node = node
        self.builder = MarkerArrayBuilder()
        self.trail = Trail()
        self._episode = None
        self.timer = None
        self.rate_hz = float(rate_hz)
        node.count['marker_messages'] = 0
        self.pub = node.create_publisher(MarkerArray, 'arm/markers', 10, event_callbacks=
                                         PublisherEventCallbacks(matched=self._on_matched))
        self._sync()

    def set_rate(self, rate_hz: float) -> None:
        """Publish at rate_hz [Hz] from now on (0: never)."""
        self.rate_hz = float(rate_hz)
        self._stop()
        self._sync()

    def _on_matched(self, _status) -> None:
        self._sync()

    def _stop(self) -> None:
        if self.timer is not None:
            self.node.destroy_timer(self.timer)
            self.timer = None

    def _sync(self) -> None:
        """Timer on while someone subscribes and the rate is > 0, else off."""
        if self.rate_hz > 0 and self.pub.get_subscription_count():
            if self.timer is None:
                self.timer = self.node.create_timer(1.0 / self.rate_hz, self.tick)
        else:
            self._stop()

    def tick(self) -> None:
        if not self.pub.get_subscription_count():   # nobody listening: compute nothing
            return
        arm = self.node.arm
        with self.node.lock:
            q, steps, episode = arm.x[0, :2].copy(), arm.sim_steps, arm.episode_id
            goal = arm.episode_info['goal'] if arm.in_episode else arm.goal_xy
        t_ns = sim_stamp_ns(steps, arm.params)
        if episode != self._episode:   # a reset: the arm jumped to the start posture
            self.trail.clear()
            self._episode = episode
        pts = arm_points(q, arm.params)
        self.trail.add(t_ns, pts[2])
        self.pub.publish(self.builder.build(scene(pts, goal, self.trail.points), t_ns))
        self.node.count['marker_messages'] += 1
