"""Evaluation workers over ROS 2 and the distributed evaluator of the ceps node.

A worker is an arm_sim node and an xcsf_policy node (use_generation:=true) in one
namespace <ns>. For each iteration the evaluator
1. publishes the Generation on /ceps/generation (TRANSIENT_LOCAL, depth 1),
2. waits for <ns>/xcsf_policy/generation_ready (std_msgs/Int64) == iteration per worker,
3. sends each ready worker a share of the request table on <ns>/arm/batch/request
   (rows: episode id e = i M + j, noise seed, q*), one share per worker at a time, the
   initial split by trial j (each worker gets every variant of its targets),
4. collects <ns>/arm/batch/result and re-queues the unanswered rows of a worker that
   disappears from the graph or does not answer within timeout_s (dispatch.Dispatcher).
The sim and the policy play the share between themselves on <ns>/arm/batch/states and
<ns>/arm/batch/muscle_activation.
"""
from __future__ import annotations

import threading
import time

import numpy as np
from arm_sim_node import batch_protocol as bp
from arm_sim_node.generation import Generation
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, Int64
from std_srvs.srv import Trigger

from .dispatch import Dispatcher
from .search import Cancelled, request_table, sample_means

LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     reliability=ReliabilityPolicy.RELIABLE)
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
GENERATION_TOPIC = '/ceps/generation'
POPULATION_TOPIC = '/ceps/population'
"""The population file's bytes (std_msgs/UInt8MultiArray, TRANSIENT_LOCAL), for workers
that cannot read the ceps node's files (xcsf_policy population_topic)."""


def ns_join(ns: str, name: str) -> str:
    ns = '/' + ns.strip('/')
    return (ns.rstrip('/') + '/' + name) if ns != '/' else '/' + name


def discover_workers(node: Node) -> list[str]:
    """Namespaces that hold both an arm_sim and an xcsf_policy node, sorted."""
    by_ns: dict[str, set[str]] = {}
    for name, ns in node.get_node_names_and_namespaces():
        by_ns.setdefault(ns, set()).add(name)
    return sorted(ns for ns, names in by_ns.items() if {'arm_sim', 'xcsf_policy'} <= names)


SHARE_RETRIES = 2
"""A worker still on the graph whose share times out gets it again this often before it is
declared failed (a lost message must not end a run with one worker)."""


def fresh_stats() -> dict:
    """The evaluator's counters at the start of a run."""
    return {'requeued_episodes': 0, 'failed_workers': [], 'rejected_results': 0,
            'shares_sent': 0, 'retried_shares': 0, 'workers': []}


class WorkerLink:
    """Publishers/subscriptions of one worker namespace; results go to a callback."""

    def __init__(self, node: Node, ns: str, on_result, on_ready, group=None):
        self.node, self.ns = node, ns
        self.request_topic = ns_join(ns, 'arm/batch/request')
        self.result_topic = ns_join(ns, 'arm/batch/result')
        self.ready_topic = ns_join(ns, 'xcsf_policy/generation_ready')
        self.ready_iteration = -1
        self.pub = node.create_publisher(Float64MultiArray, self.request_topic, RELIABLE)
        self.sub_res = node.create_subscription(
            Float64MultiArray, self.result_topic, lambda m: on_result(self, m), RELIABLE,
            callback_group=group)
        self.sub_ready = node.create_subscription(
            Int64, self.ready_topic, lambda m: on_ready(self, m), LATCHED, callback_group=group)
        self.cancel = node.create_client(Trigger, ns_join(ns, 'arm_sim/cancel_batch'),
                                         callback_group=group)

    def alive(self) -> bool:
        """Both processes on the graph: the sim listens for requests, the policy is ready."""
        return self.pub.get_subscription_count() > 0 and self.sub_ready.get_publisher_count() > 0

    def send(self, rows: np.ndarray) -> None:
        self.pub.publish(bp.to_msg(Float64MultiArray, rows))

    def cancel_batch(self) -> None:
        """Ask the sim to drop a batch still running (fire and forget)."""
        if self.cancel.service_is_ready():
            self.cancel.call_async(Trigger.Request())

    def destroy(self) -> None:
        self.node.destroy_publisher(self.pub)
        self.node.destroy_subscription(self.sub_res)
        self.node.destroy_subscription(self.sub_ready)
        self.node.destroy_client(self.cancel)


class DistributedEvaluator:
    """evaluate(gen, noise_seed) -> J (N,) over the worker processes (see module docstring).

    Called from the node's run thread; subscription callbacks (executor thread) hand
    results over through a condition variable."""

    def __init__(self, node: Node, q_trials: np.ndarray, workers: list[str] | None,
                 timeout_s: float, ready_timeout_s: float = 30.0, should_stop=None, group=None):
        self.node, self.q_trials = node, np.asarray(q_trials, dtype=np.float64)
        self.fixed = list(workers) if workers else None
        self.timeout_s, self.ready_timeout_s = float(timeout_s), float(ready_timeout_s)
        self.should_stop = should_stop or (lambda: False)
        self.group = group
        self.sim_params, self.configured = {}, {}
        self.common_noise = False
        self.pub_gen = node.create_publisher(Float64MultiArray, GENERATION_TOPIC, LATCHED)
        self.links: dict[str, WorkerLink] = {}
        self.cv = threading.Condition()
        self.disp: Dispatcher | None = None
        self.stats = fresh_stats()
        self.log = node.get_logger()

    def reset(self, q_trials: np.ndarray, workers: list[str] | None, timeout_s: float,
              ready_timeout_s: float, sim_params: dict | None = None,
              common_noise: bool = False) -> None:
        """New settings and fresh statistics for the next run (links are kept).

        sim_params (e.g. horizon, noise_std) are set on every worker's arm_sim before it
        gets its first share of the run, also on a worker that joins mid-run."""
        self.sim_params = dict(sim_params or {})
        self.configured: dict[str, dict] = {}
        self.q_trials = np.asarray(q_trials, dtype=np.float64)
        self.common_noise = bool(common_noise)
        self.fixed = list(workers) if workers else None
        self.timeout_s, self.ready_timeout_s = float(timeout_s), float(ready_timeout_s)
        self.stats = fresh_stats()

    # -- callbacks (executor thread)
    def _on_result(self, link: WorkerLink, msg) -> None:
        try:
            tab = bp.from_msg(msg, bp.RESULT_FIELDS)
        except ValueError as e:
            self.stats['rejected_results'] += 1
            self.log.error(f"{link.result_topic}: bad result table rejected: {e}")
            return
        with self.cv:
            if self.disp is not None:
                self.disp.on_result(link.ns, tab)
            self.cv.notify_all()

    def _on_ready(self, link: WorkerLink, msg) -> None:
        with self.cv:
            link.ready_iteration = int(msg.data)
            self.cv.notify_all()

    # -- workers
    def configure(self, ns: str) -> bool:
        """Set sim_params on <ns>/arm_sim (blocking, <= 5 s); False (logged) if refused."""
        if not self.sim_params or self.configured.get(ns) == self.sim_params:
            return True
        cli = self.node.create_client(SetParameters, ns_join(ns, 'arm_sim/set_parameters'),
                                      callback_group=self.group)
        try:
            why = None
            if not cli.wait_for_service(timeout_sec=5.0):
                why = 'its parameter service is not available'
            else:
                fut = cli.call_async(SetParameters.Request(parameters=[
                    Parameter(k, value=v).to_parameter_msg() for k, v in self.sim_params.items()]))
                end = time.monotonic() + 5.0
                while not fut.done() and time.monotonic() < end:
                    time.sleep(0.01)
                if not fut.done():
                    why = 'no answer to set_parameters'
                elif not all(r.successful for r in fut.result().results):
                    why = '; '.join(r.reason for r in fut.result().results if not r.successful)
        finally:
            self.node.destroy_client(cli)
        if why:
            self.log.error(f"worker {ns} not used: its arm_sim refused {self.sim_params}: {why}")
            return False
        self.configured[ns] = dict(self.sim_params)
        return True

    def worker_names(self) -> list[str]:
        return list(self.fixed) if self.fixed is not None else discover_workers(self.node)

    def refresh(self) -> list[WorkerLink]:
        """Links of the live workers now (creating links to new ones): only the named ones
        when workers are named (a link of an earlier run's worker stays, unused)."""
        names = self.worker_names()
        for ns in names:
            if ns not in self.links:
                self.links[ns] = WorkerLink(self.node, ns, self._on_result, self._on_ready,
                                            self.group)
        return [self.links[ns] for ns in names if self.links[ns].alive()]

    def wait_for_workers(self, timeout: float, settle: float = 0.5) -> list[WorkerLink]:
        """Live worker links, waiting up to `timeout` for one (for all, when the workers are
        named; the missing ones join when they come up). A new link then waits
        `settle` s, so that the latched generation_ready of an earlier run (TRANSIENT_LOCAL)
        has arrived before the next generation resets it: only readiness announced
        after a generation is published counts for it."""
        end = time.monotonic() + timeout
        fresh = [ns for ns in self.worker_names() if ns not in self.links]
        while True:
            live = self.refresh()
            enough = len(live) == len(self.fixed) if self.fixed is not None else bool(live)
            if enough or time.monotonic() > end:  # named workers: wait for all of them
                break
            time.sleep(0.1)
        if any(lk.ns in fresh for lk in live):
            time.sleep(settle)
        return live

    # -- one generation
    def __call__(self, gen: Generation, noise_seed: int) -> np.ndarray:
        live = [lk for lk in self.wait_for_workers(5.0) if self.configure(lk.ns)]
        if not live:
            raise RuntimeError("no live worker (arm_sim + xcsf_policy pair) to evaluate on")
        self.stats['workers'] = [lk.ns for lk in live]
        rows = request_table(gen, self.q_trials, noise_seed, self.common_noise)
        # shares by target (trial j = e mod M, every variant of it in one share): a policy's
        # cost per step grows with the targets in its batch (per-target sliced matching:
        # 8 variants x 15 targets cost half of 1 variant x 121), so 2 workers with half the
        # targets each do less than 2 with every target; results are keyed by episode id
        rows = rows[np.argsort(rows[:, 0].astype(np.int64) % gen.M, kind='stable')]
        disp = Dispatcher(rows, [lk.ns for lk in live], self.timeout_s)
        with self.cv:
            self.disp = disp
            for lk in live:  # only a ready sent after this generation counts (see settle)
                lk.ready_iteration = -1
        self.pub_gen.publish(gen.to_msg(Float64MultiArray))
        t_gen = time.monotonic()
        try:
            self._drive(disp, gen, t_gen)
        finally:
            with self.cv:
                self.disp = None
            for ns in list(disp.held):  # stopped or failed mid-iteration: free the sims
                self.links[ns].cancel_batch()
        self.stats['requeued_episodes'] += disp.requeued
        res = disp.table()
        self.stats['plant_steps'] = self.stats.get('plant_steps', 0) + int(res[:, 3].sum())
        self.stats['episodes'] = self.stats.get('episodes', 0) + len(res)
        return sample_means(res[:, 0], res[:, 1], gen.N, gen.M)

    def _fail(self, disp: Dispatcher, ns: str, why: str) -> None:
        n = disp.fail(ns, why)
        self.stats['failed_workers'].append({'worker': ns, 'reason': why})
        self.log.warning(f"worker {ns} failed ({why}): {n} episodes re-queued to "
                         f"{disp.live}")

    def _drive(self, disp: Dispatcher, gen: Generation, t_gen: float) -> None:
        """Hand out shares until every episode has a result. Workers that join during the
        iteration wait for the next one (a Dispatcher's worker set is fixed)."""
        last_check = 0.0
        while not disp.finished:
            if self.should_stop():
                raise Cancelled(f"stopped during iteration {gen.iteration}")
            with self.cv:
                ready = {ns for ns in disp.live if self.links[ns].ready_iteration == gen.iteration}
            for ns, share in disp.assign(ready):
                self.links[ns].send(share)
                self.stats['shares_sent'] += 1
            now = time.monotonic()
            if now - last_check > 0.25:
                last_check = now
                for ns in list(disp.live):
                    if not self.links[ns].alive():
                        self._fail(disp, ns, 'left the ROS graph')
                    elif ns not in ready and now - t_gen > self.ready_timeout_s:
                        self._fail(disp, ns, f'not ready for iteration {gen.iteration} '
                                   f'within {self.ready_timeout_s} s')
                for ns in disp.overdue():
                    self.links[ns].cancel_batch()
                    if disp.timeouts.get(ns, 0) < SHARE_RETRIES:   # still on the graph: again
                        n = disp.retry(ns)
                        self.stats['retried_shares'] += 1
                        self.log.warning(f"worker {ns}: no result within timeout_s = "
                                         f"{self.timeout_s}; its batch cancelled and its {n} "
                                         f"episodes sent again (retry {disp.timeouts[ns]} of "
                                         f"{SHARE_RETRIES})")
                    else:
                        self._fail(disp, ns, f'no result within timeout_s = {self.timeout_s} '
                                   f'({SHARE_RETRIES} retries)')
            with self.cv:
                if not disp.finished:
                    self.cv.wait(0.05)

    def close(self) -> None:
        for lk in self.links.values():
            lk.destroy()
        self.links.clear()
