"""Batch mode of the arm_sim node (rclpy): topics of batch_protocol.py over a BatchSession.

A request table on arm/batch/request starts B episodes; states go out on arm/batch/states
(at once, then after every step; a big table as several messages of batch_message_rows
rows, each answered on its own by the controllers); the batch advances when commands for
every active episode at the current step have arrived on arm/batch/muscle_activation; at
the end the result table goes out on arm/batch/result and a JSON summary on arm/episode.
A batch that gets no commands for `batch_resend_s` sends its states again (a table
published before the controller's subscription had matched is lost: volatile QoS), then
after twice that wait, and so on up to MAX_BACKOFF times it, until the step is taken (a
slow controller gets few duplicates; one that comes up late is answered within
MAX_BACKOFF x batch_resend_s). No result changes: a controller answers a state the same way twice, and
rows for a step already taken are ignored. Counters live in the owner node's `count` dict;
`~/cancel_batch` drops a running batch.
"""
from __future__ import annotations

import json
import time

import numpy as np
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from . import batch_protocol as bp
from .sim_core import BatchSession

MAX_PARTS = 8
"""A table goes out in at most this many messages."""
STALL_CHECK_S = 0.25
"""Period of the check for a batch without commands [s]."""
MAX_BACKOFF = 8.0
"""The wait between resends grows to at most this many times batch_resend_s."""


class BatchEndpoint:
    """Publishers, subscriptions and the cancel service of batch mode, on `node`."""

    def __init__(self, node):
        self.node, self.count = node, node.count
        self.session: BatchSession | None = None
        self.last: dict | None = None
        self.t0 = self.t_progress = 0.0
        self.backoff = 1.0   # the next resend waits backoff x batch_resend_s
        # a passive recorder (the experiment's DAgger plays, figure trajectories) may fall
        # behind the lock-step loop; the history holds what it has not acknowledged yet
        self.pub_states = node.create_publisher(Float64MultiArray, 'arm/batch/states',
                                                int(node.p['batch_states_depth']))
        self.pub_result = node.create_publisher(Float64MultiArray, 'arm/batch/result', 10)
        node.create_subscription(Float64MultiArray, 'arm/batch/request', self.on_request, 10)
        node.create_subscription(Float64MultiArray, 'arm/batch/muscle_activation',
                                 self.on_command, 100)
        node.create_service(Trigger, '~/cancel_batch', self.srv_cancel)
        node.create_timer(STALL_CHECK_S, self.check_stall)

    def active(self) -> int | None:
        """Active episodes of the running batch (None: no batch)."""
        s = self.session
        return None if s is None else len(s.active_ids)

    def on_request(self, msg: Float64MultiArray) -> None:
        try:
            if self.session is not None:
                raise ValueError(f"a batch of {len(self.session.ids)} episodes is still running "
                                 "(call ~/cancel_batch to drop it)")
            table = bp.from_msg(msg, bp.REQUEST_FIELDS, bp.REQUEST_MIN_FIELDS)
            sess = BatchSession(table, self.node.cfg())
        except ValueError as e:
            self.count['batch_rejected_requests'] += 1
            self.node.get_logger().error(f"arm/batch/request rejected: {e}")
            return
        self.count['batch_requests'] += 1
        self.session, self.t0, self.t_progress = sess, time.perf_counter(), time.monotonic()
        self.backoff = 1.0
        self.node.get_logger().info(f"batch of {len(sess.ids)} episodes started")
        self.publish(self.pub_states, sess.states_table())

    def publish(self, pub, table: np.ndarray) -> None:
        """Publish a table as messages of batch_message_rows rows (in row order), at most
        MAX_PARTS of them (more rows per message then: a keep-last reader of depth 10 must
        not lose any)."""
        n = max(int(self.node.p['batch_message_rows']), -(-len(table) // MAX_PARTS))
        for a in range(0, max(len(table), 1), n):
            pub.publish(bp.to_msg(Float64MultiArray, table[a:a + n]))

    def on_command(self, msg: Float64MultiArray) -> None:
        try:
            tab = bp.from_msg(msg, bp.COMMAND_FIELDS)
        except ValueError as e:
            self.count['batch_rejected_messages'] += 1
            self.node.warn(str(e)[:20], f"arm/batch/muscle_activation rejected: {e}")
            return
        sess = self.session
        if sess is None:
            self.count['batch_ignored_rows'] += len(tab)
            return
        _, ignored, clipped = sess.add_commands(tab)
        self.count['batch_ignored_rows'] += ignored
        self.count['batch_clipped_rows'] += clipped
        if not sess.ready:
            return
        sess.step()
        self.t_progress, self.backoff = time.monotonic(), 1.0
        self.count['batch_steps'] += 1
        if not sess.done:
            self.publish(self.pub_states, sess.states_table())
            return
        self.session = None
        self.publish(self.pub_result, sess.result_table())
        self.last = {**sess.summary(), 'wall_s': time.perf_counter() - self.t0}
        self.node.pub_ep.publish(String(data=json.dumps(self.last)))
        self.node.get_logger().info(f"batch of {len(sess.ids)} episodes done in "
                                    f"{self.last['wall_s']:.1f} s")

    def check_stall(self) -> None:
        """Timer: send the states again when the running batch has waited batch_resend_s
        x backoff for the commands of its step (0: never); the back-off doubles, up to
        MAX_BACKOFF."""
        sess, wait = self.session, float(self.node.p['batch_resend_s']) * self.backoff
        if sess is None or wait <= 0 or time.monotonic() - self.t_progress < wait:
            return
        self.t_progress = time.monotonic()
        self.backoff = min(2.0 * self.backoff, MAX_BACKOFF)
        self.count['batch_resends'] += 1
        missing = int(len(sess.active_ids) - np.count_nonzero(sess.have))
        self.node.warn('resend', f"batch step {sess.t}: no commands for {wait:g} s "
                       f"({missing} of {len(sess.active_ids)} episodes waiting): states sent "
                       "again", period_s=10.0)
        self.publish(self.pub_states, sess.states_table())

    def srv_cancel(self, req, resp):
        sess, self.session = self.session, None
        resp.success = sess is not None
        resp.message = json.dumps({'cancelled': 0 if sess is None else len(sess.ids)})
        return resp
