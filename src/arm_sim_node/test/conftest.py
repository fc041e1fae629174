"""Fixtures of the arm_sim node tests: an rclpy context + executor, test controllers."""
from __future__ import annotations

import json

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import PointStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from arm_sim_node import batch_protocol as bp
from arm_sim_node.sim_core import validate_goal
from tests.support import call_service, wait_for

GOAL = (-0.059, 0.44)
"""A reachable goal [m] (the centre of the learning targets)."""


def pd_policy(s: np.ndarray, idx=None) -> np.ndarray:
    """Crude joint-space controller, (A, 6) states -> (A, 6) activations (reaches often)."""
    e = s[:, :2] - s[:, 2:4] - 0.05 * s[:, 4:]
    u = np.zeros((len(s), 6))
    u[:, 0], u[:, 1] = np.clip(2 * e[:, 0], 0, 1), np.clip(-2 * e[:, 0], 0, 1)
    u[:, 2], u[:, 3] = np.clip(3 * e[:, 1], 0, 1), np.clip(-3 * e[:, 1], 0, 1)
    return u


class Client(Node):
    """Test-side node: service clients, a lock-step controller, batch controller, listeners."""

    def __init__(self, context, ns: str = '', goal=GOAL):
        super().__init__('arm_sim_test_client', namespace=ns, context=context)
        self.q_target = validate_goal(*goal)
        self.states: list[JointState] = []
        self.episodes: list[dict] = []
        self.batch_results: list[np.ndarray] = []
        self.armed = False
        self.batch_policy = None
        self.pub_u = self.create_publisher(Float64MultiArray, 'arm/muscle_activation', 100)
        self.pub_goal = self.create_publisher(
            PointStamped, 'arm/goal', QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.pub_req = self.create_publisher(Float64MultiArray, 'arm/batch/request', 10)
        self.pub_bu = self.create_publisher(Float64MultiArray, 'arm/batch/muscle_activation', 100)
        self.create_subscription(JointState, 'arm/joint_states', self.on_state, 100)
        self.create_subscription(String, 'arm/episode', lambda m: self.episodes.append(json.loads(m.data)), 10)
        self.create_subscription(Float64MultiArray, 'arm/batch/states', self.on_batch_states, 10)
        self.create_subscription(Float64MultiArray, 'arm/batch/result',
                                 lambda m: self.batch_results.append(bp.from_msg(m, bp.RESULT_FIELDS).copy()), 10)
        self.srv = {n: self.create_client(Trigger, f'arm_sim/{n}')
                    for n in ('reset', 'last_episode', 'stats', 'cancel_batch')}
        self.srv['run'] = self.create_client(SetBool, 'arm_sim/run')

    def on_state(self, msg: JointState) -> None:
        self.states.append(msg)
        if self.armed:
            s = np.concatenate([self.q_target, msg.position, msg.velocity])[None]
            self.send(pd_policy(s)[0])

    def send(self, u) -> None:
        self.pub_u.publish(Float64MultiArray(data=[float(v) for v in u]))

    def set_goal(self, x: float, y: float, z: float = 0.0) -> None:
        m = PointStamped()
        m.point.x, m.point.y, m.point.z = float(x), float(y), float(z)
        self.pub_goal.publish(m)

    def on_batch_states(self, msg) -> None:
        if self.batch_policy is None:
            return
        tab = bp.from_msg(msg, bp.STATE_FIELDS)
        u = self.batch_policy(tab[:, 2:])
        self.pub_bu.publish(bp.to_msg(Float64MultiArray, np.column_stack([tab[:, :2], u])))


class Ros:
    """One rclpy context with a single-threaded executor; nodes are destroyed at the end."""

    def __init__(self):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.nodes: list[Node] = []

    def add(self, node: Node) -> Node:
        self.nodes.append(node)
        self.ex.add_node(node)
        return node

    def sim(self, **params):
        from arm_sim_node.node import ArmSim
        over = [Parameter(k, value=v) for k, v in params.items()]
        return self.add(ArmSim(context=self.ctx, parameter_overrides=over))

    def client(self, **kw) -> Client:
        return self.add(Client(self.ctx, **kw))

    def spin(self, seconds: float) -> None:
        wait_for(lambda: False, seconds, spin=lambda p: self.ex.spin_once(timeout_sec=p))

    def until(self, pred, timeout: float = 10.0) -> bool:
        return wait_for(pred, timeout, spin=lambda p: self.ex.spin_once(timeout_sec=p))

    def call(self, client, req=None, timeout: float = 10.0):
        return call_service(client, req, timeout, ready_timeout=timeout,
                            spin=lambda p: self.ex.spin_once(timeout_sec=p))

    def close(self) -> None:
        for n in reversed(self.nodes):
            self.ex.remove_node(n)
            n.destroy_node()
        self.ex.shutdown()
        rclpy.shutdown(context=self.ctx)


@pytest.fixture
def ros():
    r = Ros()
    yield r
    r.close()


@pytest.fixture
def policy():
    return pd_policy
