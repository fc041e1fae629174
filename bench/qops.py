"""QOPS benchmarks: planning time per trajectory (duration search included), quality on the
121 test targets (full / reduced) and the controller's cost per step.

Keys: qops_plan_s_per_trajectory, qops_quality, qops_step_p99_ms (+ p50, the ROS-free
baseline beside it, and qops_step_node's publish_p50/p99: the part of the step spent in
rclpy's publish of the command, the messaging floor). The node runs with its default
rt_priority (SCHED_FIFO executor thread); qops_step_node_normal_priority is the same
measurement with rt_priority 0, beside it. Baselines of the planning time: the
same batched iLQR on one thread (numba.set_num_threads(1)), and a plain-numpy iLQR
(bench/ilqr_numpy.py) over the same duration search on QOPS_BENCH_NUMPY_TARGETS (3) test
targets.
"""
from __future__ import annotations

import importlib.util
import json
import os
import time
from pathlib import Path

import numba
import numpy as np

from arm_sim_node.task import learning_targets, reduced_indices, test_targets
from qops_node.controller import ArmController
from qops_node.execute import execute
from qops_node.planner import PlannerSettings, plan

TARGETS = {
    'qops_plan_s_per_trajectory': '<= 1 s per trajectory on 2 cores, 121 targets, duration search included',
    'qops_quality': 'all reached; mean J >= 25.85 full, >= 27.27 reduced (noise std 0.02)',
    'qops_step_p99_ms': '<= 0.5 ms (state in -> command out, in the node)',
}


def _plan_timed(xy: np.ndarray, settings: PlannerSettings) -> tuple[float, object]:
    t0 = time.perf_counter()
    p = plan(xy, settings=settings)
    return time.perf_counter() - t0, p


def _quality(p, targets, seed: int, noise_std: float, settings) -> dict:
    res, pol = execute(p, targets.q, seed=seed, noise_std=noise_std, settings=settings)
    out = {'full': res.summary(), 'replans': int(pol.replans.sum()),
           'steps_mean': float(res.steps.mean())}
    if targets.name == 'test':
        out['reduced'] = res.summary(reduced_indices(targets))
    return out


def _node_step_latency(episodes: int = 13, *qops_args: str) -> dict:
    """p50/p99 of the qops node's state callback (JointState in -> Float64MultiArray out,
    its ~/stats), with arm_sim (lock-step) and qops (ros args qops_args) as their own
    processes."""
    import os
    import tempfile
    from tests.support import NodeProcess
    spec = importlib.util.spec_from_file_location(
        'qops_rosutil', Path(__file__).resolve().parent.parent / 'src/qops_node/test/rosutil.py')
    ru = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ru)
    os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 200))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    tmp = Path(tempfile.mkdtemp(prefix='bench_qops_'))
    procs = [NodeProcess('arm_sim_node', 'arm_sim', '--ros-args', '-p', 'mode:=lockstep',
                         log=tmp / 'sim.log'),
             NodeProcess('qops_node', 'qops', '--ros-args', '-p', 'sim_mode:=lockstep',
                         *qops_args, log=tmp / 'qops.log')]
    ros = ru.Ros()
    try:
        cl = ros.client(listen_commands=False)
        if not (cl.srv['reset'].wait_for_service(timeout_sec=30.0)
                and cl.srv['stats'].wait_for_service(timeout_sec=30.0)
                and ros.until(lambda: cl.pub_goal.get_subscription_count() >= 2, 20.0)):
            return {'error': 'nodes did not come up'}
        goals = test_targets().xy[reduced_indices(test_targets())][:episodes]
        t0 = time.perf_counter()
        for g in goals:
            n = len(cl.episodes)
            cl.set_goal(*g)
            ros.until(lambda: json.loads(cl.call('stats').message)['goal'] == list(g), 5.0)
            cl.call('reset')
            ros.until(lambda: len(cl.episodes) > n, 30.0)
        wall = time.perf_counter() - t0
        st = json.loads(cl.call('stats').message)
        steps = sum(e['steps'] for e in cl.episodes)
        return {**st['step_ms'], 'rt_priority': st['rt_priority'],
                'priority_error': st['priority_error'], 'episodes': len(cl.episodes),
                'reached': [bool(e['reached']) for e in cl.episodes],
                'J': [round(e['J'], 3) for e in cl.episodes],
                'episode_steps_per_s_incl_planning': steps / wall}
    finally:
        ros.close()
        for p in procs:
            p.stop()


def _core_step_latency(n: int = 5000) -> dict:
    """Baseline: ArmController.update alone (no ROS), on the states of a planned episode."""
    ts = test_targets()
    g = ts.xy[60]
    c = ArmController()
    c.set_goal(*g)
    p = plan(g[None])
    c.set_plan(p, 0.0)
    X = p.X[0, :int(p.N[0])]
    dt = []
    for i in range(n):
        h = i % len(X)
        t0 = time.perf_counter()
        c.update(X[h] + 1e-4, h * 0.002)
        dt.append(time.perf_counter() - t0)
        c.reached = False
    d = np.array(dt) * 1e3
    return {'p50': float(np.percentile(d, 50)), 'p99': float(np.percentile(d, 99)), 'n': n}


def _numpy_baseline(test, s: PlannerSettings, n: int) -> dict:
    """Seconds per trajectory of the plain-numpy iLQR over the planner's duration search
    on n test targets spread over the grid, and how many it brings within 1 cm."""
    from bench.ilqr_numpy import solve
    idx = np.linspace(0, len(test.xy) - 1, n + 2).round().astype(int)[1:-1]
    t0, within = time.perf_counter(), 0
    for i in idx:
        best = min((solve(test.xy[i], int(N), s) for N in s.durations), key=lambda r: r['cost'])
        within += best['final_distance'] <= 0.01
    return {'s_per_trajectory': (time.perf_counter() - t0) / n, 'targets': idx.tolist(),
            'within_1cm': int(within), 'durations_searched': len(s.durations)}


def run() -> dict:
    s = PlannerSettings()
    plan(np.array([[0.0, 0.45]]), settings=s, durations=(5,))   # compile / load kernels
    test, learn = test_targets(), learning_targets(0)
    t_test, p_test = _plan_timed(test.xy, s)
    t_learn, p_learn = _plan_timed(learn.xy, s)
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        t_serial, _ = _plan_timed(test.xy, s)
    finally:
        numba.set_num_threads(threads)
    n_problems = len(s.durations)
    plain = _numpy_baseline(test, s, int(os.environ.get('QOPS_BENCH_NUMPY_TARGETS', '3')))
    timing = {
        'test_121': t_test / len(test), 'learning_100': t_learn / len(learn),
        'test_121_total_s': t_test, 'learning_100_total_s': t_learn,
        'baseline_1_thread_test_121': t_serial / len(test),
        'threads': threads, 'durations_searched': n_problems,
        'ilqr_iterations_mean': float(p_test.iterations.mean()),
        'baseline_plain_numpy_ilqr': plain}
    quality = {'test_noise_0.02': _quality(p_test, test, 0, 0.02, s),
               'learning_noise_0.02': _quality(p_learn, learn, 0, 0.02, s),
               'test_noise_0.141': _quality(p_test, test, 0, 0.141, s),
               'test_deterministic_plan': {'mean': float(np.nanmean(p_test.J)),
                                           'reached': float(p_test.reached.mean())},
               'paper': {'full': {'mean': 25.85, 'sd': 7.5}, 'reduced': {'mean': 27.27, 'sd': 1.8}},
               'plan_durations_chosen': np.bincount(np.searchsorted(s.durations, p_test.N),
                                                    minlength=n_problems).tolist()}
    node = {}
    for name, args in (('default', ()), ('normal_priority', ('-p', 'rt_priority:=0'))):
        try:
            node[name] = _node_step_latency(13, *args)
        except Exception as e:  # report, do not hide the other figures
            node[name] = {'error': repr(e)}
    core = _core_step_latency()
    d = node['default']
    return {'qops_plan_s_per_trajectory': timing, 'qops_quality': quality,
            'qops_step_p99_ms': d.get('p99', d), 'qops_step_p50_ms': d.get('p50'),
            'qops_step_node': d, 'qops_step_node_normal_priority': node['normal_priority'],
            'qops_step_core_baseline_ms': core}


if __name__ == '__main__':
    print(json.dumps(run(), indent=2))
