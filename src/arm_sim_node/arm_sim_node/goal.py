"""The /arm/goal subscription of every node: hears latched and plain publishers alike.

A goal comes either latched (RELIABLE + TRANSIENT_LOCAL: published before the node started,
it still arrives) or the way `ros2 topic pub` sends one (RELIABLE + VOLATILE). No single
DDS reader gets both: a TRANSIENT_LOCAL reader does not match a VOLATILE writer, and a
VOLATILE reader never gets the history of a latched one. So `subscribe_goal` makes two
subscriptions on the topic, feeding one callback:
- latched (TRANSIENT_LOCAL, depth 1): the history of latched publishers; its
  incompatible-QoS event (a VOLATILE publisher) is expected and not logged;
- plain (VOLATILE, depth 10): every reliable publisher, latched ones included.
A latched publisher's live samples thus arrive twice; `GoalDeduplicator` passes each sample
once. A sample is identified by the writer's source timestamp and sequence number (the same
on both deliveries, different for any other publish) with its header stamp and point.
"""
from __future__ import annotations

import struct
import threading
from collections import OrderedDict
from typing import Callable

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

GOAL_TOPIC = 'arm/goal'
GOAL_LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                          reliability=ReliabilityPolicy.RELIABLE)
GOAL_VOLATILE = QoSProfile(depth=10, durability=DurabilityPolicy.VOLATILE,
                           reliability=ReliabilityPolicy.RELIABLE)


def goal_key(msg, info: dict | None) -> tuple:
    """Identity of one published goal sample: (source timestamp [ns], publication sequence
    number, header stamp, frame, point as bytes: a NaN goal equals itself); the first two
    are None without message info."""
    info = info or {}
    h, p = msg.header, msg.point
    return (info.get('source_timestamp'), info.get('publication_sequence_number'),
            h.stamp.sec, h.stamp.nanosec, h.frame_id, struct.pack('<3d', p.x, p.y, p.z))


class GoalDeduplicator:
    """first(key) -> True the first time a key is seen among the last `memory` keys."""

    def __init__(self, memory: int = 64):
        self.memory = int(memory)
        self.seen: OrderedDict[tuple, None] = OrderedDict()
        self.duplicates = 0
        self.lock = threading.Lock()

    def first(self, key: tuple) -> bool:
        with self.lock:
            if key in self.seen:
                self.duplicates += 1
                return False
            self.seen[key] = None
            while len(self.seen) > self.memory:
                self.seen.popitem(last=False)
            return True


def subscribe_goal(node, callback: Callable, topic: str = GOAL_TOPIC, callback_group=None
                   ) -> tuple:
    """Subscribe `callback(msg: PointStamped)` to `topic` for latched and plain publishers,
    each sample once (module docstring). Returns (latched, plain, deduplicator)."""
    from geometry_msgs.msg import PointStamped
    dedup = GoalDeduplicator()

    def on_sample(msg, info) -> None:    # two arguments: rclpy passes the message info
        if dedup.first(goal_key(msg, info)):
            callback(msg)

    latched = node.create_subscription(
        PointStamped, topic, on_sample, GOAL_LATCHED, callback_group=callback_group,
        event_callbacks=SubscriptionEventCallbacks(incompatible_qos=lambda _event: None))
    plain = node.create_subscription(PointStamped, topic, on_sample, GOAL_VOLATILE,
                                     callback_group=callback_group)
    return latched, plain, dedup
