"""Test helpers: one rclpy context whose executor spins in a thread.

A single-threaded executor, as the nodes' own main()s spin: rclpy's MultiThreadedExecutor
wakes again at once while a ready message waits for a worker thread to take it, and that
busy loop holds the GIL from the worker for Python's 5 ms switch interval each time. A
lock-step episode of sim + qops took ~20 s there (150 ms a step) against 0.2 s here, and
ran past its 30 s wait on a loaded machine."""
from __future__ import annotations

import json
import threading

import numpy as np
import rclpy
from geometry_msgs.msg import PointStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from arm_sim_node import batch_protocol as bp
from tests.support import call_service, wait_for


class Client(Node):
    """Sets goals, calls services, listens to episode and batch results."""

    def __init__(self, context, ns: str = '', listen_commands: bool = True):
        super().__init__('qops_test_client', namespace=ns, context=context)
        self.episodes: list[dict] = []
        self.batch_results: list[np.ndarray] = []
        self.commands = 0
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             reliability=ReliabilityPolicy.RELIABLE)
        self.pub_goal = self.create_publisher(PointStamped, 'arm/goal', latched)
        self.pub_req = self.create_publisher(Float64MultiArray, 'arm/batch/request', 10)
        self.create_subscription(String, 'arm/episode', self._on_episode, 10)
        self.create_subscription(Float64MultiArray, 'arm/batch/result', self._on_result, 10)
        if listen_commands:  # (a benchmark leaves the commands to the simulator alone)
            self.create_subscription(Float64MultiArray, 'arm/muscle_activation', self._on_cmd,
                                     100)
        self.srv = {'reset': self.create_client(Trigger, 'arm_sim/reset'),
                    'sim_stats': self.create_client(Trigger, 'arm_sim/stats')}
        for n in ('plan_targets', 'record_demonstrations', 'stats'):
            self.srv[n] = self.create_client(Trigger, f'qops/{n}')
        self.srv['active'] = self.create_client(SetBool, 'qops/active')

    def _on_episode(self, m):
        d = json.loads(m.data)
        if 'episode' in d and 'J' in d:
            self.episodes.append(d)

    def _on_result(self, m):
        self.batch_results.append(bp.from_msg(m, bp.RESULT_FIELDS).copy())

    def _on_cmd(self, m):
        self.commands += 1

    def set_goal(self, x: float, y: float) -> None:
        m = PointStamped()
        m.header.frame_id = 'arm_base'
        m.point.x, m.point.y = float(x), float(y)
        self.pub_goal.publish(m)

    def call(self, name: str, req=None, timeout: float = 30.0, idempotent: bool = True):
        return call_service(self.srv[name], req, timeout, ready_timeout=10.0,
                            idempotent=idempotent)

    def set_active(self, on: bool):
        return self.call('active', SetBool.Request(data=bool(on)))


class Ros:
    """rclpy context + SingleThreadedExecutor spinning in a background thread."""

    def __init__(self):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.nodes: list[Node] = []
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        try:
            self.ex.spin()
        except Exception:   # shutdown races end the thread
            pass

    def add(self, node: Node) -> Node:
        self.nodes.append(node)
        self.ex.add_node(node)
        return node

    def sim(self, **params):
        from arm_sim_node.node import ArmSim
        return self.add(ArmSim(context=self.ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in params.items()]))

    def qops(self, **params):
        from qops_node.node import Qops
        return self.add(Qops(context=self.ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in params.items()]))

    def client(self, **kw) -> Client:
        return self.add(Client(self.ctx, **kw))

    @staticmethod
    def until(pred, timeout: float = 10.0) -> bool:
        return wait_for(pred, timeout)

    def close(self) -> None:
        for n in reversed(self.nodes):
            self.ex.remove_node(n)
            n.destroy_node()
        self.ex.shutdown(timeout_sec=2.0)
        rclpy.shutdown(context=self.ctx)
        self.thread.join(5.0)
