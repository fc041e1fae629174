"""Evaluation workers over ROS 2 and the distributed evaluator of the ceps node.

A worker is an arm_sim node and an xcsf_policy node (use_generation:=true) in one
namespace <ns>. For each iteration the evaluator
1. publishes the Generation on /ceps/generation (TRANSIENT_LOCAL, depth 1),
2. waits for <ns>/xcsf_policy/generation_ready (std_msgs/Int64) == iteration per worker,
3. sends each ready worker a share of the request table on <ns>/arm/batch/request
   (rows: episode id e = i M + j, noise seed, q*), one share per worker at a time, the
   initial split by trial j (each worker gets every variant of its targets),
4. collects <ns>/arm/batch/result and re-queues the unanswered rows of a worker that
   disappears from the graph, is restarted (its sim's or policy's endpoint changed) or does
   not answer within timeout_s (dispatch.Dispatcher);
5. takes a failed worker back in mid-iteration once its restarted processes have loaded
   the generation (it plays re-queued rows); with no worker left it waits up to
   no_worker_timeout_s for one, then raises AllWorkersFailed.
The sim and the policy play the share between themselves on <ns>/arm/batch/states and
<ns>/arm/batch/muscle_activation.
A gradient generation (gen.gradient, the gradient optimiser) is played the same way, but an
episode counts as done when its gradient arrives on <ns>/xcsf_policy/gradient (the policy
node's backward pass over the share, with the sim's result rows), not on the sim's result.
A recorded generation (gen.recorded = k: the distill rule's winner of the generation before,
gen.record) is not sent: each worker whose processes are the ones that played that
generation is expected to answer, from the episodes its policy node kept, the variant-k
episodes its sim played there (Dispatcher.expect); what its answer leaves out, and the
episodes of a worker that failed or was restarted since, are played as usual.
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

from .dispatch import AllWorkersFailed, Dispatcher, TrialCosts
from .driver import sim_readers
from .search import Cancelled, by_trial, request_table, sample_means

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


SHARE_HISTORY = 100
"""Iterations whose shares (episodes, seconds per worker) stats['share_history'] keeps."""
SHARE_RETRIES = 2
"""A worker still on the graph whose share times out gets it again this often before it is
declared failed (a lost message must not end a run with one worker)."""


def fresh_stats() -> dict:
    """The evaluator's counters at the start of a run."""
    return {'requeued_episodes': 0, 'failed_workers': [], 'rejected_results': 0,
            'shares_sent': 0, 'retried_shares': 0, 'workers': [], 'worker_failures': 0,
            'worker_rejoins': 0, 'requeued_shares': 0}


def fault_counts(stats: dict) -> dict:
    """The fault counters of evaluator stats (for ~/status, progress, summaries)."""
    return {k: stats.get(k, 0) for k in ('worker_failures', 'worker_rejoins',
                                         'requeued_shares', 'requeued_episodes',
                                         'retried_shares')}


def restarted(before: tuple | None, now: tuple) -> bool:
    """Whether a worker's incarnation (WorkerLink.incarnation) has an endpoint it did not
    have before (a new process); endpoints that only disappear are not a restart."""
    if before is None:
        return False
    return any(set(n) - set(b) for b, n in zip(before, now))


class WorkerLink:
    """Publishers/subscriptions of one worker namespace; results go to a callback."""

    def __init__(self, node: Node, ns: str, on_result, on_ready, on_gradient, group=None):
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
        self.sub_grad = node.create_subscription(
            Float64MultiArray, ns_join(ns, 'xcsf_policy/gradient'), lambda m: on_gradient(self, m),
            RELIABLE, callback_group=group)
        self.cancel = node.create_client(Trigger, ns_join(ns, 'arm_sim/cancel_batch'),
                                         callback_group=group)

    def _sim_readers(self) -> list:
        """The request topic's readers that are the worker's sim (the policy node reads the
        requests too, for gradients)."""
        return sim_readers(self.node, self.request_topic)

    def alive(self) -> bool:
        """Both processes on the graph: the sim listens for requests, the policy's ready
        writer has matched our reader. Read from incarnation(): the match alone can come
        before the graph lists the writer, and an incarnation taken then, without it, would
        read the writer's arrival as a restart."""
        sim, pol = self.incarnation()
        return self.sub_ready.get_publisher_count() > 0 and bool(sim) and bool(pol)

    def incarnation(self) -> tuple:
        """Endpoint ids of the worker's sim (request reader) and policy (ready writer): a
        restarted process has new ones, even before the graph forgets the dead one."""
        sim = [bytes(e.endpoint_gid) for e in self._sim_readers()]
        pol = [bytes(e.endpoint_gid) for e in self.node.get_publishers_info_by_topic(
            self.ready_topic) if e.node_name == 'xcsf_policy']
        return tuple(sorted(sim)), tuple(sorted(pol))

    def send(self, rows: np.ndarray) -> None:
        self.pub.publish(bp.to_msg(Float64MultiArray, rows))

    def cancel_batch(self, wait_s: float = 0.0) -> None:
        """Ask the sim to drop a batch still running (fire and forget; or wait up to wait_s
        for the answer: a batch left by an earlier ceps process must be gone before a share
        is sent)."""
        if wait_s > 0 and not self.cancel.service_is_ready():
            self.cancel.wait_for_service(timeout_sec=wait_s)
        if self.cancel.service_is_ready():
            fut = self.cancel.call_async(Trigger.Request())
            end = time.monotonic() + wait_s
            while wait_s > 0 and not fut.done() and time.monotonic() < end:
                time.sleep(0.01)

    def destroy(self) -> None:
        self.node.destroy_publisher(self.pub)
        self.node.destroy_subscription(self.sub_res)
        self.node.destroy_subscription(self.sub_ready)
        self.node.destroy_subscription(self.sub_grad)
        self.node.destroy_client(self.cancel)


class DistributedEvaluator:
    """evaluate(gen, noise_seed) -> J (N,) over the worker processes (see module docstring).

    Called from the node's run thread; subscription callbacks (executor thread) hand
    results over through a condition variable."""

    def __init__(self, node: Node, q_trials: np.ndarray, workers: list[str] | None,
                 timeout_s: float, ready_timeout_s: float = 30.0, should_stop=None, group=None,
                 no_worker_timeout_s: float = 60.0):
        self.node, self.q_trials = node, np.asarray(q_trials, dtype=np.float64)
        self.fixed = list(workers) if workers else None
        self.timeout_s, self.ready_timeout_s = float(timeout_s), float(ready_timeout_s)
        self.no_worker_timeout_s = float(no_worker_timeout_s)
        self.cleared: set[str] = set()    # workers whose sim was told to drop an old batch
        self.incarnations: dict[str, tuple] = {}   # worker -> endpoints when it got a share
        self.should_stop = should_stop or (lambda: False)
        self.group = group
        self.sim_params, self.configured = {}, {}
        self.common_noise = False
        self.pub_gen = node.create_publisher(Float64MultiArray, GENERATION_TOPIC, LATCHED)
        self.links: dict[str, WorkerLink] = {}
        self.cv = threading.Condition()
        self.disp: Dispatcher | None = None
        self.grad_iteration: int | None = None   # set while a gradient generation plays
        self.grad_parts: list[tuple] = []   # (episode ids, EpisodeGradients) per message
        self.kept: dict | None = None   # the last recorded generation: who played what
        self._costs: tuple[bytes, TrialCosts] | None = None   # (targets, their costs)
        self.stats = fresh_stats()
        self.log = node.get_logger()

    def reset(self, q_trials: np.ndarray, workers: list[str] | None, timeout_s: float,
              ready_timeout_s: float, sim_params: dict | None = None,
              common_noise: bool = False, no_worker_timeout_s: float = 60.0) -> None:
        """New settings and fresh statistics for the next run (links are kept).

        sim_params (e.g. horizon, noise_std) are set on every worker's arm_sim before it
        gets its first share of the run, also on a worker that joins mid-run."""
        self.sim_params = dict(sim_params or {})
        self.configured: dict[str, dict] = {}
        self.q_trials = np.asarray(q_trials, dtype=np.float64)
        self.common_noise = bool(common_noise)
        self.fixed = list(workers) if workers else None
        self.timeout_s, self.ready_timeout_s = float(timeout_s), float(ready_timeout_s)
        self.no_worker_timeout_s = float(no_worker_timeout_s)
        self.stats = fresh_stats()
        self.kept = None

    # -- callbacks (executor thread)
    def _on_result(self, link: WorkerLink, msg) -> None:
        if self.grad_iteration is not None:   # the gradients bring the results
            return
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

    def _on_gradient(self, link: WorkerLink, msg) -> None:
        from xcsf_policy_node import gradient_msg
        try:
            it, res, grads = gradient_msg.from_msg(msg)
        except ValueError as e:
            self.stats['rejected_results'] += 1
            self.log.error(f"{link.ns}/xcsf_policy/gradient: bad message rejected: {e}")
            return
        with self.cv:
            if self.disp is None or it != self.grad_iteration:
                return   # a late answer of an earlier iteration
            self.grad_parts.append((res[:, 0].astype(np.int64), grads))
            self.disp.on_result(link.ns, res)
            back = self.disp.release(link.ns)   # a recorded answer: the rest are played
            if back:
                self.log.info(f"worker {link.ns} answered {len(res)} recorded episodes of "
                              f"iteration {it}; {back} more are played")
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
                                            self._on_gradient, self.group)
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
    def _usable(self) -> list[WorkerLink]:
        """Live workers now, configured and freed of a batch left by an earlier ceps
        process; with none, waits up to no_worker_timeout_s for one (AllWorkersFailed)."""
        end = time.monotonic() + self.no_worker_timeout_s
        timeout = 5.0
        while True:
            live = [lk for lk in self.wait_for_workers(timeout) if self.configure(lk.ns)]
            if live:
                break
            if self.should_stop():
                raise Cancelled('stopped while waiting for a worker')
            if time.monotonic() > end:
                raise AllWorkersFailed(
                    f"no live worker (arm_sim + xcsf_policy pair) for no_worker_timeout_s = "
                    f"{self.no_worker_timeout_s} s (failed: {self.stats['failed_workers']})")
            timeout = 1.0
        for lk in live:
            if lk.ns not in self.cleared:
                lk.cancel_batch(wait_s=2.0)
                self.cleared.add(lk.ns)
        return live

    def __call__(self, gen: Generation, noise_seed: int) -> np.ndarray:
        res = self._play(gen, noise_seed)
        return sample_means(res[:, 0], res[:, 1], gen.N, gen.M)

    def results(self, gen: Generation, noise_seed: int,
                q_trials: np.ndarray | None = None) -> np.ndarray:
        """Result rows (N M, 5) of the generation's episodes over the workers, in episode
        id order; q_trials (gen.M, 2): other trials than the search's."""
        res = self._play(gen, noise_seed, q_trials)
        return res[np.argsort(res[:, 0], kind='stable')]

    def gradient(self, gen: Generation, noise_seed: int) -> tuple:
        """(results (N M, 5) in episode order, their EpisodeGradients) of a gradient generation
        (its variants are all differentiated), over the workers."""
        from xcsf_policy_node.policy_gradient import EpisodeGradients
        with self.cv:
            self.grad_iteration, self.grad_parts = gen.iteration, []
        try:
            res = self.results(gen, noise_seed)
        finally:
            with self.cv:
                self.grad_iteration, parts = None, self.grad_parts
                self.grad_parts = []
        ids = np.concatenate([i for i, _ in parts])
        grads = EpisodeGradients.concatenate([g for _, g in parts])
        first = {int(e): k for k, e in reversed(list(enumerate(ids)))}   # a retried share: once
        return res, grads.subset(np.array([first[int(e)] for e in res[:, 0]], np.int64))

    def _trial_costs(self, M: int, q_trials: np.ndarray) -> TrialCosts:
        """What the rows of these targets cost (for the split): kept while the targets stay
        the same, new when they change."""
        key = q_trials.tobytes()
        if self._costs is None or self._costs[0] != key:
            self._costs = (key, TrialCosts(M))
        return self._costs[1]

    def _play(self, gen: Generation, noise_seed: int,
              q_trials: np.ndarray | None = None) -> np.ndarray:
        """Result rows (N M, 5) of a generation's episodes (request order)."""
        q = self.q_trials if q_trials is None else np.asarray(q_trials, dtype=np.float64)
        live = self._usable()
        self.stats['workers'] = [lk.ns for lk in live]
        # shares by target (8 variants x 15 targets cost half of 1 variant x 121): 2 workers
        # with half the targets each do less than 2 with every target; results by episode id
        rows = by_trial(request_table(gen, q, noise_seed, self.common_noise), gen.M)
        costs = self._trial_costs(gen.M, q)
        disp = Dispatcher(rows, [lk.ns for lk in live], self.timeout_s,
                          weights=costs.weights(rows[:, 0]))
        with self.cv:
            self.disp = disp
            for lk in self.links.values():  # only a ready sent after this generation counts
                lk.ready_iteration = -1     # (see settle); a worker down now may come back
        self.incarnations = {lk.ns: lk.incarnation() for lk in live}
        if gen.recorded >= 0:
            self._expect_kept(disp, gen)
        self.pub_gen.publish(gen.to_msg(Float64MultiArray))
        t_gen = time.monotonic()
        try:
            self._drive(disp, gen, t_gen)
        finally:
            with self.cv:
                self.disp = None
            for ns in list(disp.held):  # stopped or failed mid-iteration: free the sims
                self.links[ns].cancel_batch()
        res = disp.table()
        if gen.record:
            self.kept = {'iteration': gen.iteration, 'M': gen.M,
                         'incarnations': dict(self.incarnations),
                         'ids': {ns: disp.ids[disp.answered_by == ns] for ns in disp.live}}
        for _, ids, seconds in disp.played:
            costs.update(ids, seconds)
        history = self.stats.setdefault('share_history', [])   # [episodes, seconds] per
        history.append({w: [int(ids.size), round(s, 3)] for w, ids, s in disp.played})
        del history[:-SHARE_HISTORY]                             # worker, recent iterations
        played = ~disp.recalled
        self.stats['plant_steps'] = self.stats.get('plant_steps', 0) + int(res[played, 3].sum())
        self.stats['episodes'] = self.stats.get('episodes', 0) + int(played.sum())
        self.stats['recalled_episodes'] = self.stats.get('recalled_episodes', 0) + \
            int(disp.recalled.sum())
        return res

    def _expect_kept(self, disp: Dispatcher, gen: Generation) -> None:
        """A recorded generation: each live worker whose processes played the kept
        generation answers its variant-k episodes from its records (Dispatcher.expect)."""
        kept, k, M = self.kept, gen.recorded, gen.M
        if kept is None or kept['iteration'] != gen.iteration or kept['M'] != M:
            return
        for ns in disp.live:
            before = kept['incarnations'].get(ns)
            if before is None or restarted(before, self.incarnations[ns]):
                continue   # a new process keeps nothing
            ids = kept['ids'].get(ns, np.zeros(0, np.int64))
            disp.expect(ns, ids[ids // M == k] - k * M)

    def _fail(self, disp: Dispatcher, ns: str, why: str) -> None:
        n = disp.fail(ns, why)
        self.links[ns].cancel_batch()            # a surviving sim drops the share
        self.stats['failed_workers'].append({'worker': ns, 'reason': why})
        self.stats['worker_failures'] += 1
        self.stats['requeued_episodes'] += n     # counted now: also when the run then fails
        self.stats['requeued_shares'] += int(n > 0)
        self.configured.pop(ns, None)            # a restarted sim has its start-up settings
        with self.cv:
            self.links[ns].ready_iteration = -1  # its restart announces the generation again
        self.log.warning(f"worker {ns} failed ({why}): {n} episodes re-queued to "
                         f"{disp.live or 'the next worker to come back'}")

    def _rejoin(self, disp: Dispatcher, gen: Generation) -> None:
        """Take back in the workers (restarted, or new) that are up and have loaded this
        generation."""
        for ns, lk in list(self.links.items()):   # links made later join the next iteration
            if ns in disp.live:
                continue
            with self.cv:
                ready = lk.ready_iteration == gen.iteration
            if ready and lk.alive() and self.configure(ns) and disp.join(ns):
                self.incarnations[ns] = lk.incarnation()
                self.stats['worker_rejoins'] += 1
                self.log.info(f"worker {ns} back in iteration {gen.iteration}: it takes "
                              f"re-queued episodes")

    def _check_workers(self, disp: Dispatcher, gen: Generation, ready: set, t_gen: float,
                       now: float) -> None:
        """Fail the workers that left the graph, were restarted, are not ready in time or
        whose share timed out too often; take back the ones that came back."""
        for ns in list(disp.live):
            lk = self.links[ns]
            inc = lk.incarnation()
            if not lk.alive():
                self._fail(disp, ns, 'left the ROS graph')
            elif restarted(self.incarnations.get(ns), inc):
                self._fail(disp, ns, 'restarted (a process of the worker is new)')
            elif ns not in ready and now - t_gen > self.ready_timeout_s:
                self._fail(disp, ns, f'not ready for iteration {gen.iteration} '
                           f'within {self.ready_timeout_s} s')
            else:
                self.incarnations[ns] = inc   # endpoints of a dead process dropped late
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
        self._rejoin(disp, gen)

    def _drive(self, disp: Dispatcher, gen: Generation, t_gen: float) -> None:
        """Hand out shares until every episode has a result; a worker that comes back (or a
        new one) during the iteration joins it. With no live worker for no_worker_timeout_s:
        AllWorkersFailed."""
        last_check, t_empty = 0.0, None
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
                self._check_workers(disp, gen, ready, t_gen, now)
                t_empty = None if disp.live else (t_empty or now)
                if t_empty is not None and now - t_empty > self.no_worker_timeout_s:
                    raise AllWorkersFailed(
                        f"no worker left for no_worker_timeout_s = {self.no_worker_timeout_s} s "
                        f"in iteration {gen.iteration} ({disp.unplayed()} episodes unplayed; "
                        f"failed: {disp.failed})")
            with self.cv:
                if not disp.finished:
                    self.cv.wait(0.05)

    def close(self) -> None:
        for lk in self.links.values():
            lk.destroy()
        self.links.clear()
