"""Test helpers: the qops test client, and the nodes in one context spun in a thread."""
from __future__ import annotations

import json

import numpy as np
from geometry_msgs.msg import PointStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from arm_sim_node import batch_protocol as bp
from tests.support import SpunContext, call_service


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


class Ros(SpunContext):
    """The sim, qops and test client nodes in one SpunContext (tests.support)."""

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
