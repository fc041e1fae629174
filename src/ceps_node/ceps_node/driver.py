"""SystemDriver: drive the running nodes through their services, parameters and topics.

An importable client in the style of nav2_simple_commander: each method sends a request,
spins until the answer arrives (or a timeout) and returns the result. Used by the
experiment pipeline and by tests; it never needs to share a process with a node.
"""
from __future__ import annotations

import json
import time

import numpy as np
import rclpy
from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import (QoSCompatibility, QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy,
                       qos_check_compatible)
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from arm_sim_node import batch_protocol as bp
from arm_sim_node.dds import use_project_profile


class DriverError(RuntimeError):
    """A service refused a request, timed out, or a node is not there."""


SETTLE_S = 0.3  # s spun after a service first appears (its response side to match) ...
SETTLE_ONCE_S = 1.0  # ... before a request that is sent only once
RESEND_S = 3.0  # s before an unanswered idempotent request is sent again (then doubling)
RELIABLE = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                      durability=QoSDurabilityPolicy.VOLATILE)
RECORD = QoSProfile(depth=4096, reliability=QoSReliabilityPolicy.RELIABLE,
                    durability=QoSDurabilityPolicy.VOLATILE)
"""For recording every states message of a batch: the sim publishes one per step, faster
than the driver's Python callback may take them, and a depth of 10 lost some."""
RECORD_GRACE_S = 5.0
"""Time a play waits at most after its results for the states messages still on their way
[s]: without it the last steps' states of some episodes were lost in each of 20 DAgger plays
(studies/recording_loss.py)."""
RECORD_ATTEMPTS = 3
"""Plays of one request until every recorded episode holds all its steps (run_batch)."""


class SystemDriver:
    """Client of the system's nodes (one rclpy node, spun only while waiting)."""

    def __init__(self, name: str = 'experiment_driver'):
        if not rclpy.ok():
            use_project_profile()
            rclpy.init()
        self.node = rclpy.create_node(name)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._clients: dict = {}
        self.resends = 0  # idempotent requests sent again for want of an answer

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown()

    def __enter__(self) -> 'SystemDriver':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- waiting
    def spin_until(self, predicate, timeout: float, what: str, period: float = 0.05,
                   check=None, quiet: bool = False) -> bool:
        """Spin until predicate() is true; `check()` (e.g. Launcher.check) runs every period.
        At the timeout: raise DriverError, or return False if `quiet`; True otherwise.
        A spin that returns at once (nothing to wait for) is followed by a short sleep, so
        the loop never busy-waits."""
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end:
                if quiet:
                    return False
                raise DriverError(f"timed out after {timeout:.0f} s waiting for {what}")
            if check is not None:
                check()
            t0 = time.monotonic()
            self.executor.spin_once(timeout_sec=period)
            if time.monotonic() - t0 < 1e-3:
                time.sleep(min(period, 0.005))
        return True

    def _client(self, srv_type, name: str):
        key = (srv_type, name)
        if key not in self._clients:
            self._clients[key] = self.node.create_client(srv_type, name)
        return self._clients[key]

    def wait_for_service(self, srv_type, name: str, timeout: float = 30.0, check=None,
                         settle: float = SETTLE_S):
        """Wait until `name` is there. The first time, spin `settle` s more: service_is_ready
        only says our request reaches the server; its response writer may not have matched
        our response reader yet, and a response sent before that is dropped (Fast DDS waits
        100 ms, then drops it: ros2/rmw_fastrtps#842)."""
        cli = self._client(srv_type, name)
        if not cli.service_is_ready():
            self.spin_until(cli.service_is_ready, timeout, f"service {name}", check=check)
            self.spin_until(lambda: False, settle, '', check=check, quiet=True)
        return cli

    def call(self, srv_type, name: str, request, timeout: float = 60.0, check=None,
             idempotent: bool = True):
        """Call `name` and return its response. An idempotent request with no answer is
        sent again after RESEND_S, then after twice as long, ... (a lost response, see
        wait_for_service); the first answer wins. Others are sent once, after a longer settle."""
        cli = self.wait_for_service(srv_type, name, min(timeout, 30.0), check,
                                    SETTLE_S if idempotent else SETTLE_ONCE_S)
        fut = first_answer(cli, request, timeout, idempotent,
                           lambda done, t: self.spin_until(done, t, '', check=check, quiet=True),
                           on_resend=self._count_resend)
        if fut.exception() is not None:
            raise DriverError(f"{name} failed: {fut.exception()}")
        return fut.result()

    def _count_resend(self) -> None:
        self.resends += 1

    # -- standard services
    def trigger(self, name: str, timeout: float = 60.0, check=None, idempotent: bool = True) -> dict:
        """Call a Trigger service; returns its JSON message (or {'message': text}). Pass
        idempotent=False for a request that must not run twice (start a job)."""
        res = self.call(Trigger, name, Trigger.Request(), timeout, check, idempotent)
        data = _json_or_text(res.message)
        if not res.success:
            raise DriverError(f"{name} refused: {res.message}")
        return data

    def set_bool(self, name: str, value: bool, timeout: float = 30.0) -> dict:
        res = self.call(SetBool, name, SetBool.Request(data=bool(value)), timeout)
        if not res.success:
            raise DriverError(f"{name}({value}) refused: {res.message}")
        return _json_or_text(res.message)

    def set_parameters(self, node_name: str, params: dict, timeout: float = 30.0) -> None:
        """Set parameters of a running node (fully qualified name, e.g. '/w0/arm_sim')."""
        req = SetParameters.Request(
            parameters=[Parameter(k, value=_param_value(v)).to_parameter_msg() for k, v in params.items()])
        res = self.call(SetParameters, f"{node_name}/set_parameters", req, timeout)
        bad = [(k, r.reason) for k, r in zip(params, res.results) if not r.successful]
        if bad:
            raise DriverError(f"{node_name} rejected parameters: {bad}")

    def subscribe_json(self, topic: str) -> tuple[list, object]:
        """Collect the JSON messages of a std_msgs/String topic: (list filled while
        spinning, subscription to destroy_subscription when done)."""
        got: list[dict] = []
        sub = self.node.create_subscription(String, topic, lambda m: got.append(_json_or_text(m.data)),
                                            RELIABLE)
        return got, sub

    # -- batch episodes through the simulator's topics
    def run_batch(self, namespace: str, q_targets: np.ndarray, seed: int,
                  episode_ids: np.ndarray | None = None, record=(),
                  timeout: float = 600.0, check=None) -> tuple[np.ndarray, dict]:
        """Play episodes toward q_targets (B, 2) on the worker at `namespace` with whatever
        controller is active there; returns (result table (B, 5) in request order,
        {episode id: (steps, 8) state rows, one per step t = 0 .. steps - 1} of the episode
        ids listed in `record`). A states message resent by the sim is kept once; states still
        on their way when the results arrive are waited for (RECORD_GRACE_S). A recording
        that lost messages all the same (the sim's history overflowing while this process
        falls behind) is completed by playing the same request again, up to
        RECORD_ATTEMPTS times: the same request is the same episodes, bit for bit (noise by
        episode id and seed); the results are the first play's. DriverError if a recording
        is still incomplete."""
        ns = namespace.rstrip('/')
        ids = np.arange(len(q_targets)) if episode_ids is None else np.asarray(episode_ids)
        req = np.column_stack([ids, np.full(len(ids), seed), np.asarray(q_targets, float)])
        rec_ids = np.unique(np.asarray(list(record), dtype=np.int64))
        blocks: list[np.ndarray] = []
        table = None
        for attempt in range(RECORD_ATTEMPTS):
            got = self._play(ns, req, rec_ids, blocks, timeout, check)
            table = got if table is None else table
            rows = by_episode(blocks)
            short = incomplete(rows, table, rec_ids)
            if not short:
                return table, rows
            self.node.get_logger().warning(
                f"recording of {len(short)} episode(s) on {ns} lost states (attempt "
                f"{attempt + 1}/{RECORD_ATTEMPTS}); playing the same request again")
        raise DriverError(f"recording on {ns} still incomplete after {RECORD_ATTEMPTS} plays "
                          f"(episodes {sorted(short)[:5]} ...)")

    def _play(self, ns: str, req: np.ndarray, rec_ids: np.ndarray, blocks: list,
              timeout: float, check) -> np.ndarray:
        """One play of request req (B, 4) on ns: the result table (B, 5) in request order;
        the states rows (m, 8) of episodes rec_ids each states message brings are appended
        to blocks (one array per message: the callback keeps pace with the lock-step)."""
        results: list[np.ndarray] = []

        def on_result(msg):
            results.append(bp.from_msg(msg, bp.RESULT_FIELDS).copy())

        def on_states(msg):
            t = bp.from_msg(msg, bp.STATE_FIELDS)
            keep = t[np.isin(t[:, 0], rec_ids)]
            if len(keep):
                blocks.append(keep.copy())

        topic = f"{ns}/arm/batch/request"
        pub = self.node.create_publisher(Float64MultiArray, topic, RELIABLE)
        sub_r = self.node.create_subscription(Float64MultiArray, f"{ns}/arm/batch/result", on_result, RELIABLE)
        sub_s = self.node.create_subscription(Float64MultiArray, f"{ns}/arm/batch/states", on_states,
                                              RECORD) if len(rec_ids) else None
        ids = req[:, 0]
        try:
            subs = [sub for sub in (sub_r, sub_s) if sub is not None]
            self.spin_until(lambda: bool(sim_readers(self.node, topic)) and matched_all(
                self.node, pub, topic) and all(sub.get_publisher_count() > 0 for sub in subs),
                min(30.0, timeout), f"the simulator on {topic}", check=check)
            self.executor.spin_once(timeout_sec=0.2)  # the sim's side of the match, too
            pub.publish(bp.to_msg(Float64MultiArray, req))
            want = set(int(i) for i in ids)
            got: dict[int, np.ndarray] = {}

            def complete():
                while results:
                    for row in results.pop():
                        got[int(row[0])] = row
                return want.issubset(got)
            self.spin_until(complete, timeout, f"batch results from {ns}", check=check)
            table = np.stack([got[int(i)] for i in ids])
            end = time.monotonic() + RECORD_GRACE_S   # states still queued behind the result
            while len(rec_ids) and time.monotonic() < end and incomplete(
                    by_episode(blocks), table, rec_ids):
                self.executor.spin_once(timeout_sec=0.05)
        finally:
            self.node.destroy_publisher(pub)
            self.node.destroy_subscription(sub_r)
            if sub_s is not None:
                self.node.destroy_subscription(sub_s)
        return table


def sim_readers(node, request_topic: str) -> list:
    """The readers of a batch request topic that are a simulator's (node arm_sim): the
    xcsf_policy node reads the requests too (gradients), so a request sent when only its
    reader is there is lost to the sim (volatile QoS)."""
    return [e for e in node.get_subscriptions_info_by_topic(request_topic)
            if e.node_name == 'arm_sim']


def matched_all(node, pub, topic: str) -> bool:
    """Has pub matched every reader the graph lists on topic that its QoS can serve? A
    listed reader not matched yet would miss a volatile message published now (the graph
    and the match are told apart); one with incompatible QoS never matches and is not
    waited for. False while pub's own entry is not on the graph yet."""
    mine = [e for e in node.get_publishers_info_by_topic(topic)
            if e.node_name == node.get_name() and e.node_namespace == node.get_namespace()]
    if not mine:
        return False
    served = sum(qos_check_compatible(mine[0].qos_profile, e.qos_profile)[0] !=
                 QoSCompatibility.ERROR for e in node.get_subscriptions_info_by_topic(topic))
    return pub.get_subscription_count() >= served


def first_answer(cli, request, timeout: float, idempotent: bool, wait, on_resend=None):
    """Send `request` on client `cli`; returns the future answered first. An
    idempotent request with no answer is sent again after RESEND_S, then after twice as
    long, ... (a response can be lost right after discovery: SystemDriver.wait_for_service);
    the late answers of the others are dropped. wait(done, seconds) -> bool spins the
    client's executor until done() or the time is up; on_resend() is called before each
    resend. DriverError after `timeout` s."""
    futures = [cli.call_async(request)]
    end = time.monotonic() + timeout
    step = RESEND_S if idempotent else timeout
    try:
        while not wait(lambda: any(f.done() for f in futures),
                       max(0.0, min(step, end - time.monotonic()))):
            if time.monotonic() >= end:
                raise DriverError(f"timed out after {timeout:.0f} s waiting for the answer of "
                                  f"{cli.srv_name}")
            if on_resend is not None:
                on_resend()
            futures.append(cli.call_async(request))
            step *= 2
    finally:
        for f in futures:
            cli.remove_pending_request(f)
    return next(f for f in futures if f.done())


def _json_or_text(text: str) -> dict:
    try:
        data = json.loads(text)
        return data if isinstance(data, dict) else {'value': data}
    except (json.JSONDecodeError, TypeError):
        return {'message': text}


def _param_value(v):
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (list, tuple)) and v and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                 for x in v) and any(isinstance(x, float) for x in v):
        return [float(x) for x in v]
    return v


def by_episode(blocks: list[np.ndarray]) -> dict[int, np.ndarray]:
    """State rows (STATE_FIELDS) of several messages grouped by episode: {id: (n, 8)}, one
    row per step t (the first to arrive: a resent or replayed step is kept once), by t."""
    if not blocks:
        return {}
    r = np.concatenate(blocks)
    r = r[np.lexsort((r[:, 1], r[:, 0]))]   # stable: a step's rows stay in arrival order
    first = np.ones(len(r), dtype=bool)
    first[1:] = (r[1:, 0] != r[:-1, 0]) | (r[1:, 1] != r[:-1, 1])
    r = r[first]
    ids, start = np.unique(r[:, 0], return_index=True)
    return {int(i): part for i, part in zip(ids, np.split(r, start[1:]))}


def incomplete(recorded: dict[int, np.ndarray], table: np.ndarray, ids) -> set[int]:
    """Episode ids among `ids` whose recorded rows (by_episode) do not hold every step
    t = 0 .. steps - 1 of their result row (table (B, 5), RESULT_FIELDS)."""
    steps = {int(r[0]): int(r[3]) for r in table}
    return {int(i) for i in ids if int(i) not in recorded
            or not np.array_equal(recorded[int(i)][:, 1], np.arange(steps[int(i)]))}
