"""A goal publisher of its own, as a user's process: `python tests/goal_publisher.py
DURABILITY X Y [HOLD_S [TOPIC]]` publishes one PointStamped on TOPIC (default
/arm/goal; RELIABLE; VOLATILE as
`ros2 topic pub` by default, or TRANSIENT_LOCAL, latched) and keeps the writer up HOLD_S
seconds (a latched goal lives as long as its writer). With VOLATILE, and with
TRANSIENT_LOCAL when XCSF_ARM_GOAL_WAIT=N is set, it first waits for N matched readers
(`ros2 topic pub -w`). Prints 'published' once the sample is out."""
from __future__ import annotations

import os
import sys
import time

import rclpy
from geometry_msgs.msg import PointStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy


def main(argv: list[str]) -> int:
    durability, x, y = argv[0], float(argv[1]), float(argv[2])
    hold = float(argv[3]) if len(argv) > 3 else 30.0
    topic = argv[4] if len(argv) > 4 else '/arm/goal'
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability={'volatile': DurabilityPolicy.VOLATILE,
                                 'transient_local': DurabilityPolicy.TRANSIENT_LOCAL}[durability])
    wait = int(os.environ.get('XCSF_ARM_GOAL_WAIT', '1' if durability == 'volatile' else '0'))
    rclpy.init()
    node = rclpy.create_node('goal_publisher')
    try:
        pub = node.create_publisher(PointStamped, topic, qos)
        end = time.monotonic() + 60.0
        while pub.get_subscription_count() < wait and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        msg = PointStamped()
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.header.frame_id = 'arm_base'
        msg.point.x, msg.point.y = x, y
        pub.publish(msg)
        print('published', flush=True)
        end = time.monotonic() + hold
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.1)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
