"""The arm_sim node as a process: lock-step closed-loop rate across two processes (with the
bare cross-process round trip as baseline), and real-time stepping at 500 Hz for 10 s.

    python -m bench.run sim_node
    python -m bench.sim_node echo      # the baseline's echo process (started by run())

Lock-step: the sim runs in its own process (mode lockstep, free-running arm); this process
is the trivial controller (zero activation on every joint state). Baseline: the same
controller against an echo process that answers every command with a JointState and does
nothing else. Real time: the sim process in its default mode (SCHED_FIFO stepping
thread, rt_priority 20) for 10 s after 2 s of warm-up; missed steps and lateness come
from its own schedule (~/stats), the achieved rate from its step counter. The same run
with rt_priority 0 (normal scheduling) is reported beside, with the machine's load.
Markers (arm/markers, 30 Hz by default): real time with `markers_rate_hz:=0` (`baseline`),
with the default and nobody subscribed (`no_subscriber`), and with this process subscribed
and receiving them (`subscriber`), interleaved over BENCH_MARKER_ROUNDS rounds (2).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
WORK = ROOT / 'bench' / 'work'
LOCKSTEP_S = float(os.environ.get('BENCH_LOCKSTEP_SECONDS', '3.0'))
REALTIME_S = float(os.environ.get('BENCH_REALTIME_SECONDS', '10.0'))

TARGETS = {
    'lockstep_steps_per_s': '>= 1500 steps/s',
    'lockstep_roundtrip_per_s': 'baseline: bare cross-process round trip (~2700/s)',
    'realtime_missed_steps': '0 in 10 s at 500 Hz',
    'realtime_p99_lateness_ms': '< 1 ms',
    'realtime_markers_p99_lateness_ms': 'no_subscriber = baseline (markers off); subscriber < 1 ms',
    'realtime_markers_missed_steps': 'no_subscriber = baseline; subscriber 0',
}


def _env() -> None:
    os.environ.setdefault('ROS_DOMAIN_ID', str(201 + os.getpid() % 30))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'


def echo_main() -> int:
    """Baseline peer: every Float64MultiArray on arm/muscle_activation -> one JointState."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    rclpy.init()
    node = rclpy.create_node('arm_echo')
    pub = node.create_publisher(JointState, 'arm/joint_states', 10)
    js = JointState(name=['shoulder', 'elbow'], position=[0.5, 0.59], velocity=[0.0, 0.0])
    node.create_subscription(Float64MultiArray, 'arm/muscle_activation', lambda m: pub.publish(js), 100)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _closed_loop_rate(ctx, seconds: float) -> float:
    """Steps/s of this process as the controller: one command per joint state received."""
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    node = ctx['rclpy'].create_node('bench_controller', context=ctx['ctx'])
    ex = SingleThreadedExecutor(context=ctx['ctx'])
    ex.add_node(node)
    pub = node.create_publisher(Float64MultiArray, 'arm/muscle_activation', 100)
    cmd = Float64MultiArray(data=[0.0] * 6)
    n = [0]

    def on_state(_msg):
        n[0] += 1
        pub.publish(cmd)
    node.create_subscription(JointState, 'arm/joint_states', on_state, 100)
    try:
        end = time.monotonic() + 30
        while pub.get_subscription_count() == 0 or node.count_publishers('arm/joint_states') == 0:
            ex.spin_once(timeout_sec=0.05)
            if time.monotonic() > end:
                raise RuntimeError('peer process not discovered in 30 s')
        time.sleep(0.5)   # let the reliable connection settle both ways
        pub.publish(cmd)  # prime the loop (keep it primed: one command in flight)
        t0 = time.monotonic()
        warm = t0 + 0.5
        n0 = None
        while True:
            ex.spin_once(timeout_sec=0.1)
            now = time.monotonic()
            if n0 is None and now >= warm:
                n0, t0 = n[0], now
            if n0 is not None and now - t0 >= seconds:
                return (n[0] - n0) / (now - t0)
            if n[0] == 0 and now - t0 > 5:
                raise RuntimeError('no joint state came back')
    finally:
        ex.remove_node(node)
        node.destroy_node()
        ex.shutdown()


class _Stats:
    """Calls a Trigger service returning JSON, from one long-lived node."""

    def __init__(self, ctx, name: str):
        from rclpy.executors import SingleThreadedExecutor
        from std_srvs.srv import Trigger

        self.node = ctx['rclpy'].create_node('bench_stats', context=ctx['ctx'])
        self.ex = SingleThreadedExecutor(context=ctx['ctx'])
        self.ex.add_node(self.node)
        self.cl = self.node.create_client(Trigger, name)
        self.req = Trigger.Request()

    def __call__(self) -> dict:
        if not self.cl.wait_for_service(timeout_sec=30):
            raise RuntimeError(f'{self.cl.srv_name} not available')
        fut = self.cl.call_async(self.req)
        self.ex.spin_until_future_complete(fut, timeout_sec=10)
        return json.loads(fut.result().message)

    def close(self) -> None:
        self.ex.remove_node(self.node)
        self.node.destroy_node()
        self.ex.shutdown()


class _MarkerListener:
    """Subscribes to /arm/markers and receives them in a thread of its own."""

    def __init__(self, ctx):
        from rclpy.executors import SingleThreadedExecutor
        from visualization_msgs.msg import MarkerArray

        self.node = ctx['rclpy'].create_node('bench_markers', context=ctx['ctx'])
        self.ex = SingleThreadedExecutor(context=ctx['ctx'])
        self.ex.add_node(self.node)
        self.n = 0
        self.node.create_subscription(MarkerArray, '/arm/markers', self._on_msg, 10)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _on_msg(self, _msg) -> None:
        self.n += 1

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.ex.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.ex.remove_node(self.node)
        self.node.destroy_node()
        self.ex.shutdown()


def _realtime(ctx, log: Path, *args: str, markers_listener: bool = False) -> dict:
    """Run the sim in real time: 2 s warm-up, then REALTIME_S seconds measured (with
    markers_listener, this process receives arm/markers all along)."""
    from tests.support import NodeProcess

    sim = NodeProcess('arm_sim_node', 'arm_sim', '--ros-args', *args, log=log)
    stats = _Stats(ctx, '/arm_sim/stats')
    listener = _MarkerListener(ctx) if markers_listener else None
    try:
        stats()
        time.sleep(2.0)
        a = stats()
        n0 = listener.n if listener else 0
        t0 = time.monotonic()
        time.sleep(REALTIME_S)
        b = stats()
        wall = time.monotonic() - t0
        received = (listener.n - n0) if listener else 0
    finally:
        if listener:
            listener.close()
        stats.close()
        sim.stop()
    rt = b['realtime']
    return {'markers_published_per_s': round((b.get('marker_messages', 0) -
                                              a.get('marker_messages', 0)) / wall, 1),
            'markers_received_per_s': round(received / wall, 1),
            'missed_steps': rt['missed_steps'] - a['realtime']['missed_steps'],
            'lateness_ms_p99': round(rt['lateness_ms_p99'], 4),
            'lateness_ms_p50': round(rt['lateness_ms_p50'], 4),
            'lateness_ms_max': round(rt['lateness_ms_max'], 4),
            'seconds': round(wall, 2),
            'achieved_rate_hz': round((rt['loop_steps'] - a['realtime']['loop_steps']) / wall, 1),
            'window_steps': rt['window'], 'loop_errors': b['loop_errors'],
            'rt_priority': rt['rt_priority'], 'priority_error': rt['priority_error']}


MARKER_ROUNDS = int(os.environ.get('BENCH_MARKER_ROUNDS', '2'))
MARKER_RUNS = {'baseline': ('-p', 'markers_rate_hz:=0.0'), 'no_subscriber': (), 'subscriber': ()}


def _markers(ctx) -> dict:
    """Real time with markers off (baseline), on with nobody subscribed, and on with this
    process receiving them, interleaved over MARKER_ROUNDS rounds (load drifts): per
    case the median p99 lateness and the total of missed steps."""
    runs: dict = {k: [] for k in MARKER_RUNS}
    for r in range(MARKER_ROUNDS):
        for case, args in MARKER_RUNS.items():
            runs[case].append(_realtime(ctx, WORK / f'arm_sim_realtime_{case}_{r}.log', *args,
                                        markers_listener=case == 'subscriber'))
    return {'realtime_markers_p99_lateness_ms': {
                k: round(float(np.median([x['lateness_ms_p99'] for x in v])), 4)
                for k, v in runs.items()},
            'realtime_markers_missed_steps': {k: sum(x['missed_steps'] for x in v)
                                              for k, v in runs.items()},
            'realtime_markers_detail': {
                'rounds': MARKER_ROUNDS, 'seconds_each': REALTIME_S,
                'load_avg_1min': os.getloadavg()[0],
                **{k: {f: [x[f] for x in v] for f in (
                    'lateness_ms_p99', 'lateness_ms_p50', 'lateness_ms_max', 'missed_steps',
                    'achieved_rate_hz', 'markers_published_per_s', 'markers_received_per_s')}
                   for k, v in runs.items()}}}


def run() -> dict:
    _env()
    sys.path.insert(0, str(ROOT))
    import rclpy
    from tests.support import NodeProcess

    WORK.mkdir(parents=True, exist_ok=True)
    ctx = {'rclpy': rclpy, 'ctx': rclpy.Context()}
    rclpy.init(context=ctx['ctx'])
    out: dict = {}
    try:
        echo = subprocess.Popen([sys.executable, '-m', 'bench.sim_node', 'echo'], cwd=ROOT,
                                stdout=open(WORK / 'echo.log', 'wb'), stderr=subprocess.STDOUT,
                                start_new_session=True)
        try:
            out['lockstep_roundtrip_per_s'] = round(_closed_loop_rate(ctx, LOCKSTEP_S))
        finally:
            os.killpg(echo.pid, 2)
            echo.wait(10)
        sim = NodeProcess('arm_sim_node', 'arm_sim', '--ros-args', '-p', 'mode:=lockstep',
                          log=WORK / 'arm_sim_lockstep.log')
        try:
            out['lockstep_steps_per_s'] = round(_closed_loop_rate(ctx, LOCKSTEP_S))
        finally:
            sim.stop()
        rt = _realtime(ctx, WORK / 'arm_sim_realtime.log')
        out['realtime_missed_steps'] = rt.pop('missed_steps')
        out['realtime_p99_lateness_ms'] = rt.pop('lateness_ms_p99')
        out['realtime_detail'] = rt
        out['realtime_normal_priority'] = _realtime(ctx, WORK / 'arm_sim_realtime_nice.log',
                                                    '-p', 'rt_priority:=0')
        out['realtime_normal_priority']['load_avg_1min'] = os.getloadavg()[0]
        out.update(_markers(ctx))
    finally:
        rclpy.shutdown(context=ctx['ctx'])
    return out


if __name__ == '__main__':
    _env()
    if sys.argv[1:] == ['echo']:
        sys.exit(echo_main())
    print(json.dumps(run(), indent=1))
