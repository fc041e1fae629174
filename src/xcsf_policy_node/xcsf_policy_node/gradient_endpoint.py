"""The xcsf_policy node's gradient endpoint: for a generation with gradient = true it records
the batch rows it answers, and when the sim publishes a share's results it backpropagates
through those episodes and publishes their gradients (gradient_msg) on xcsf_policy/gradient.

A played-only generation with record = true (the distill rule's first) is recorded too,
with its results, and kept (episode_records.KeptGeneration): when the recorded generation
after it arrives (recorded = k, mu alone, which is that generation's variant k), the node
answers it at once from what it kept, one message with the variant-k episodes it played,
differentiated and not played again (none: an empty message, so that the ceps node plays
the rest without waiting for a timeout).

The noise keys come from the share's request (arm/batch/request, read here too) and the
noise std from the generation (the ceps node sets the same on the sims), so the backward
pass meets the very noise the sim applied.
"""
from __future__ import annotations

import time

import numpy as np
from std_msgs.msg import Float64MultiArray

from arm_sim_node import batch_protocol as bp

from . import gradient_msg
from .episode_records import KeptGeneration
from .policy_gradient import EpisodeRecorder, generation_gradients, kept_gradients, no_gradients


class GradientEndpoint:
    def __init__(self, node, group):
        self.node = node
        self.recorder = EpisodeRecorder()
        self.keys: dict[int, int] = {}
        self.kept = KeptGeneration()
        self.count = {'gradient_shares': 0, 'gradient_episodes': 0, 'gradient_errors': 0,
                      'recorded_episodes': 0}
        self.seconds = 0.0
        self.pub = node.create_publisher(Float64MultiArray, 'xcsf_policy/gradient', 10)
        node.create_subscription(Float64MultiArray, 'arm/batch/request', self.on_request, 10,
                                 callback_group=group)
        node.create_subscription(Float64MultiArray, 'arm/batch/result', self.on_result, 10,
                                 callback_group=group)

    def _current(self):
        gen = self.node.variants.generation
        return gen if gen is not None and self.node.p['use_generation'] else None

    def generation(self):
        """The gradient generation the node plays, else None (also while use_generation is
        false: the batches answered then, an evaluation's, are not the generation's)."""
        gen = self._current()
        return gen if gen is not None and gen.gradient else None

    def recording(self):
        """The recorded (played-only, record = true) generation the node plays, else None."""
        gen = self._current()
        return gen if gen is not None and gen.record else None

    def reset(self, gen=None) -> None:
        """A new generation (gen): forget what was recorded; keep a recorded one's episodes
        from now on. What a recorded generation after it needs stays until `answer_kept`."""
        self.recorder.clear()
        self.keys.clear()
        if gen is not None and gen.recorded >= 0:
            return   # answer_kept needs what the generation before it kept
        if gen is not None and gen.record:
            self.kept.start(gen.iteration, gen.M)
        else:
            self.kept.start(None)

    def record(self, tab: np.ndarray, u: np.ndarray) -> None:
        """Batch state rows answered (episode, t, q*, x) (A, 8) and the activations (A, 6)."""
        if self.generation() is not None:
            self.recorder.add(tab[:, 0], tab[:, 1], tab[:, 2:8], u)
        elif self.recording() is not None:
            self.kept.recorder.add(tab[:, 0], tab[:, 1], tab[:, 2:8], u)

    def on_request(self, msg) -> None:
        gradient, recording = self.generation() is not None, self.recording() is not None
        if not (gradient or recording):
            return
        try:
            rows = bp.from_msg(msg, bp.REQUEST_FIELDS, bp.REQUEST_MIN_FIELDS)
        except ValueError:
            return   # the sim rejects it and says why
        if recording:
            self.kept.add_requests(rows)
        else:
            self.keys.update(zip(rows[:, 0].astype(np.int64).tolist(),
                                 bp.request_keys(rows).tolist()))

    def on_result(self, msg) -> None:
        if self.recording() is not None:
            try:
                self.kept.add_results(bp.from_msg(msg, bp.RESULT_FIELDS))
            except ValueError:
                pass   # a malformed table is the ceps node's to reject
            return
        gen = self.generation()
        if gen is None:
            return
        log = self.node.get_logger()
        try:
            res = bp.from_msg(msg, bp.RESULT_FIELDS)
            ids = res[:, 0].astype(np.int64)
            missing = [int(e) for e in ids if int(e) not in self.keys]
            if missing:
                raise ValueError(f"no request seen for episodes {missing[:5]}")
            keys = np.array([self.keys.pop(int(e)) for e in ids], np.uint64)
            t0 = time.perf_counter()
            with self.node.lock:
                grads = generation_gradients(self.node.model, gen, self.recorder, ids, keys)
            self.seconds += time.perf_counter() - t0
        except ValueError as e:
            self.count['gradient_errors'] += 1
            log.error(f"xcsf_policy/gradient: share not differentiated: {e}")
            return
        self._publish(gen, res, grads)

    def answer_kept(self) -> None:
        """Answer the recorded generation now in use (recorded = k) from the kept one: the
        variant-k episodes this node played there, differentiated (maybe none); then forget
        them (a share of this generation sent later is played and differentiated as usual)."""
        gen = self.generation()
        if gen is None or gen.recorded < 0:
            return
        t0 = time.perf_counter()
        try:
            with self.node.lock:
                res, grads = kept_gradients(self.node.model, gen, self.kept)
        except ValueError as e:
            self.count['gradient_errors'] += 1
            self.node.get_logger().error(f"xcsf_policy/gradient: the kept episodes of "
                                         f"iteration {gen.iteration} not differentiated: {e}")
            res, grads = no_gradients(self.node.model, gen)
        finally:
            self.kept.start(None)
        self.seconds += time.perf_counter() - t0
        self.count['recorded_episodes'] += len(res)
        self._publish(gen, res, grads)

    def _publish(self, gen, res: np.ndarray, grads) -> None:
        self.pub.publish(gradient_msg.to_msg(Float64MultiArray, gen.iteration, res, grads))
        self.count['gradient_shares'] += 1
        self.count['gradient_episodes'] += len(res)
