"""Goals from any publisher (issue 21): arm_sim, qops and xcsf_policy, each its own process,
hear a goal latched before they started (TRANSIENT_LOCAL) and one sent the way `ros2 topic
pub` sends it (VOLATILE), each sample once, with no incompatible-QoS warning. The publishers
are processes of their own (tests/goal_publisher.py)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import rclpy
from std_srvs.srv import Trigger

from arm_sim_node import task
from tests.support import ROOT, NodeProcess, call_service, wait_for

PUBLISHER = ROOT / 'tests' / 'goal_publisher.py'
# node -> (package, executable, service with the goal's JSON, how it reports the goal)
NODES = {'arm_sim': ('arm_sim_node', 'arm_sim', 'stats', 'goal'),
         'qops': ('qops_node', 'qops', 'stats', 'goal'),
         'xcsf_policy': ('xcsf_policy_node', 'xcsf_policy', 'info', 'goal_q')}


@pytest.fixture
def client():
    if not rclpy.ok():
        rclpy.init()
    node = rclpy.create_node('goal_test_client')
    yield node
    node.destroy_node()
    rclpy.try_shutdown()


@pytest.mark.parametrize('name', list(NODES))
def test_latched_and_volatile_goals_arrive_once(name, start_node, client, tmp_path):
    pkg, exe, srv, field = NODES[name]
    ns = f'/gq_{name}'
    a, b, c = (task.test_targets().xy[k] for k in (60, 24, 96))
    started = []

    def publish(durability, xy, wait=None):
        p = NodeProcess.script(PUBLISHER, durability, *map(str, xy), '30', f'{ns}/arm/goal',
                               log=tmp_path / f'pub{len(started)}.log',
                               env=None if wait is None else {'XCSF_ARM_GOAL_WAIT': str(wait)})
        started.append(p)
        return p

    def expect(xy):
        return list(xy) if field == 'goal' else task.targets_from_xy([xy]).q[0].tolist()

    cli = client.create_client(Trigger, f'{ns}/{name}/{srv}')
    spin = lambda t: rclpy.spin_once(client, timeout_sec=t)  # noqa: E731

    def state():
        return json.loads(call_service(cli, spin=spin, ready_timeout=60.0).message)

    def arrived(xy, count):
        st = state()
        return st['goals'] == count and st[field] is not None and \
            np.allclose(st[field], expect(xy), atol=1e-9)

    try:
        # 1. latched before the node starts: the writer's history reaches it
        pub_a = publish('transient_local', a)
        assert wait_for(lambda: 'published' in pub_a.output(), 30), pub_a.output()
        node = start_node(pkg, exe, '--ros-args', '-r', f'__ns:={ns}')
        assert wait_for(lambda: arrived(a, 1), 60, period=0.2), (state(), node.output())
        # 2. the default QoS of `ros2 topic pub` (RELIABLE + VOLATILE)
        pub_b = publish('volatile', b)
        assert wait_for(lambda: arrived(b, 2), 30, period=0.2), (state(), node.output())
        # 3. a latched writer publishing live matches both readers: passed once
        pub_c = publish('transient_local', c, wait=2)
        assert wait_for(lambda: 'published' in pub_c.output(), 30), pub_c.output()
        assert wait_for(lambda: arrived(c, 3), 30, period=0.2), (state(), node.output())
        wait_for(lambda: False, 1.0, spin=spin)      # a second delivery would come by now
        assert arrived(c, 3), state()
        assert 'incompatible' not in node.output().lower(), node.output()
        assert node.alive()
    finally:
        for p in started:
            p.stop()
