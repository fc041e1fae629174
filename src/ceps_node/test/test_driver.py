"""SystemDriver.call against a real service in another rclpy context (own DDS participant):
an unanswered idempotent request is sent again, a non-idempotent one never is; recorded
states grouped by episode and checked complete; a batch request waits for the sim itself,
not any reader of its topic."""
from __future__ import annotations

import time
from contextlib import contextmanager

import numpy as np
import pytest
import rclpy
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool

from ceps_node import driver as drv_mod
from ceps_node.driver import DriverError, SystemDriver
from tests.support import SpunContext


@contextmanager
def spinning_node(name: str, namespace: str | None = None):
    """A node in an rclpy context of its own (its own DDS participant), spun on a thread."""
    spun = SpunContext()
    try:
        yield spun.add(rclpy.create_node(name, namespace=namespace, context=spun.ctx))
    finally:
        spun.close()


class SlowServer:
    """A SetBool service `/driver_test/slow` (on a spinning_node) whose first answer takes
    `first_s`."""

    def __init__(self, first_s: float):
        self.first_s, self.requests = first_s, []

    def on_request(self, req, resp):
        self.requests.append(req.data)
        if len(self.requests) == 1:
            time.sleep(self.first_s)
        resp.success, resp.message = True, f'{{"n": {len(self.requests)}}}'
        return resp


@pytest.fixture
def server():
    s = SlowServer(first_s=1.5)
    with spinning_node('driver_test_server') as node:
        node.create_service(SetBool, '/driver_test/slow', s.on_request)
        yield s


def test_unanswered_idempotent_request_is_sent_again(server, monkeypatch):
    monkeypatch.setattr(drv_mod, 'RESEND_S', 0.3)
    with SystemDriver('driver_test_client') as d:
        res = d.call(SetBool, '/driver_test/slow', SetBool.Request(data=True), timeout=20.0)
        assert res.success and res.message == '{"n": 1}'   # the first answer wins
        assert d.resends >= 2                               # 0.3 s, then 0.6 s, ... < 1.5 s
        d.spin_until(lambda: False, 1.0, '', quiet=True)    # the resent requests arrive too
        assert len(server.requests) == 1 + d.resends
        assert not d._client(SetBool, '/driver_test/slow')._pending_requests  # answers dropped


def test_non_idempotent_request_is_sent_once(server, monkeypatch):
    monkeypatch.setattr(drv_mod, 'RESEND_S', 0.3)
    with SystemDriver('driver_test_client') as d:
        res = d.call(SetBool, '/driver_test/slow', SetBool.Request(data=False), timeout=20.0,
                     idempotent=False)
        assert res.success and d.resends == 0 and server.requests == [False]


def test_no_answer_is_a_clear_timeout(server, monkeypatch):
    monkeypatch.setattr(drv_mod, 'RESEND_S', 0.2)
    server.first_s = 3.0
    with SystemDriver('driver_test_client') as d:
        with pytest.raises(DriverError, match=r'timed out after 1 s waiting for the answer of /driver_test/slow'):
            d.call(SetBool, '/driver_test/slow', SetBool.Request(data=True), timeout=1.0)
        assert d.resends >= 1


def test_recorded_states_are_grouped_once_per_step_and_checked_complete():
    from ceps_node.driver import by_episode, incomplete
    row = lambda e, t, v: [e, t, 0.1, 0.2] + [v] * 4   # noqa: E731
    first = np.array([row(1, 0, 1.0), row(2, 0, 2.0)])
    second = np.array([row(1, 1, 3.0), row(2, 1, 4.0)])
    replayed = np.array([row(1, 0, 9.0)])              # a step again: the first one is kept
    rec = by_episode([first, second, replayed])
    assert sorted(rec) == [1, 2] and rec[1][:, 4].tolist() == [1.0, 3.0]
    results = np.array([[1, -1.0, 0, 2, 0.1], [2, -1.0, 0, 3, 0.1], [3, -1.0, 0, 1, 0.1]])
    # episode 2 took 3 steps (t = 2 missing), episode 3 was never recorded
    assert incomplete(rec, results, [1, 2, 3]) == {2, 3} and incomplete(rec, results, [1]) == set()
    assert by_episode([]) == {}


def test_a_batch_request_waits_for_the_sim_not_the_policy_reading_it():
    """The xcsf_policy node reads arm/batch/request too (gradients): a request sent when
    only its reader is there would be lost to the sim. Here a node named xcsf_policy reads
    the requests and a result writer is up, but no arm_sim: nothing is sent."""
    got = []
    with spinning_node('xcsf_policy', '/drv_nosim') as node:
        node.create_subscription(Float64MultiArray, 'arm/batch/request', got.append, 10)
        node.create_publisher(Float64MultiArray, 'arm/batch/result', 10)
        with SystemDriver('driver_test_batch') as d:
            with pytest.raises(DriverError, match='the simulator on /drv_nosim/arm/batch/request'):
                d.run_batch('/drv_nosim', np.zeros((2, 2)), 0, timeout=4.0)
    assert got == []


def test_a_request_waits_for_every_reader_it_can_serve_not_the_incompatible_one():
    """matched_all: every QoS-compatible reader the graph lists is matched by our writer
    (a volatile message reaches each), a TRANSIENT_LOCAL reader (never matched by a
    volatile writer) is not waited for."""
    from rclpy.qos import QoSDurabilityPolicy, QoSProfile
    latched = QoSProfile(depth=1, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
    with spinning_node('readers', '/drv_match') as other:
        other.create_subscription(Float64MultiArray, 'topic', lambda m: None, latched)
        with SystemDriver('driver_test_match') as d:
            pub = d.node.create_publisher(Float64MultiArray, '/drv_match/topic', drv_mod.RELIABLE)
            d.spin_until(lambda: len(d.node.get_subscriptions_info_by_topic(
                '/drv_match/topic')) == 1, 10.0, 'the latched reader on the graph')
            d.spin_until(lambda: drv_mod.matched_all(d.node, pub, '/drv_match/topic'), 10.0,
                         'our own writer on the graph')
            assert pub.get_subscription_count() == 0     # nothing to serve: not waited for
            other.create_subscription(Float64MultiArray, 'topic', lambda m: None, 10)
            d.spin_until(lambda: len(d.node.get_subscriptions_info_by_topic(
                '/drv_match/topic')) == 2, 10.0, 'the second reader on the graph')
            d.spin_until(lambda: drv_mod.matched_all(d.node, pub, '/drv_match/topic'), 10.0,
                         'the match')
            assert pub.get_subscription_count() == 1
