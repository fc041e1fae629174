"""What one lock-step message costs a worker node, apart from its work (docs/ceps_node.md).

    python studies/messaging_cost.py [--core 1] [--rows 10 1936]

1. `spin_once`: the executor's cost to dispatch one ready callback (a guard condition
   triggered before each call) on a bare node, on the arm_sim node and on the xcsf_policy
   node, with rclpy's default QoS event handlers on every publisher and subscription
   (as the nodes are) and without them (`use_default_callbacks=False`).
2. A ping-pong between two processes pinned to one core (as a namespace-host's pair is):
   a Float64MultiArray table of R x 8 values each way, the bench's UDPv4 profile; wall
   time per round trip and the sender's CPU time.

Prints a JSON object per table row. The machine's speed drifts by 1.5x within minutes:
compare rows of one run only.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def spin_cost(events: bool, calls: int = 2000) -> list[dict]:
    """ms per spin_once dispatching one guard-condition callback, per node kind."""
    import rclpy
    from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    if not events:
        pub, sub = Node.create_publisher, Node.create_subscription
        Node.create_publisher = lambda self, *a, **k: pub(self, *a, **{
            'event_callbacks': PublisherEventCallbacks(use_default_callbacks=False), **k})
        Node.create_subscription = lambda self, *a, **k: sub(self, *a, **{
            'event_callbacks': SubscriptionEventCallbacks(use_default_callbacks=False), **k})
    rclpy.init()
    from arm_sim_node.node import ArmSim
    from xcsf_policy_node.node import XCSFPolicyNode
    out = []
    for make in (lambda: Node('bare'), ArmSim, XCSFPolicyNode):
        node = make()
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        gc = node.create_guard_condition(lambda: None)
        for k in range(calls + 50):
            if k == 50:
                t0 = time.perf_counter()
            gc.trigger()
            ex.spin_once(timeout_sec=0)
        out.append({'table': 'spin_once', 'node': node.get_name(), 'event_handlers': events,
                    'waitables': len(list(node.waitables)),
                    'ms': (time.perf_counter() - t0) / calls * 1e3})
        ex.remove_node(node)
        node.destroy_node()
    rclpy.shutdown()
    return out


def ping_pong(role: str, rows: int, n: int = 600) -> None:
    """One side of the ping-pong ('a' measures and prints; 'b' answers)."""
    import array

    import numpy as np
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64MultiArray
    rclpy.init()
    node = rclpy.create_node(f'pp_{role}')
    data = array.array('d', np.random.default_rng(0).random(rows * 8).tobytes())
    pub = node.create_publisher(Float64MultiArray, 'ping' if role == 'a' else 'pong', 10)
    got = {'k': 0}

    def send():
        m = Float64MultiArray()
        m.data = data
        pub.publish(m)

    def on(msg):
        np.frombuffer(msg.data, dtype=np.float64)
        if role == 'b':
            send()
            return
        got['k'] += 1
        if got['k'] == 20:
            got['t0'], got['c0'] = time.perf_counter(), time.process_time()
        if got['k'] == 20 + n:
            print(json.dumps({'table': 'ping_pong', 'rows': rows,
                              'ms_round_trip': (time.perf_counter() - got['t0']) / n * 1e3,
                              'sender_cpu_ms': (time.process_time() - got['c0']) / n * 1e3}),
                  flush=True)
            got['done'] = True
            return
        send()
    node.create_subscription(Float64MultiArray, 'pong' if role == 'a' else 'ping', on, 10)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    if role == 'a':
        while pub.get_subscription_count() == 0 or node.count_publishers('pong') == 0:
            ex.spin_once(timeout_sec=0.1)
        time.sleep(1.0)
        send()
    while rclpy.ok() and not got.get('done'):
        ex.spin_once(timeout_sec=0.5)
    node.destroy_node()
    rclpy.shutdown()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--core', default='1', help='the core (taskset -c) of every process')
    ap.add_argument('--rows', type=int, nargs='+', default=[10, 1936])
    ap.add_argument('--role', help=argparse.SUPPRESS)
    ap.add_argument('--spin', choices=['events', 'none'], help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.role:
        return ping_pong(a.role, a.rows[0])
    if a.spin:
        for row in spin_cost(a.spin == 'events'):
            print(json.dumps(row), flush=True)
        return
    from arm_sim_node.dds import UDP_PROFILE
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
           'ROS_DOMAIN_ID': os.environ.get('ROS_DOMAIN_ID', str(100 + os.getpid() % 100)),
           'FASTRTPS_DEFAULT_PROFILES_FILE': str(UDP_PROFILE), 'NUMBA_NUM_THREADS': '1'}
    me = ['taskset', '-c', a.core, sys.executable, __file__]
    for spin in ('events', 'none'):
        subprocess.run(me + ['--spin', spin], env=env, cwd=ROOT, check=True)
    for rows in a.rows:
        b = subprocess.Popen(me + ['--role', 'b', '--rows', str(rows)], env=env, cwd=ROOT,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             start_new_session=True)
        try:
            subprocess.run(me + ['--role', 'a', '--rows', str(rows)], env=env, cwd=ROOT,
                           check=True, timeout=120)
        finally:
            os.killpg(b.pid, signal.SIGINT)
            b.wait(10)


if __name__ == '__main__':
    main()
