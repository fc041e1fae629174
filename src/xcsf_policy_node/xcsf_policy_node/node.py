"""The xcsf_policy node: the XCSF policy as a controller on the arm topics (single arm and
batch mode, optionally with CEPS theta variants), training from demonstrations, population
files. Thin: learning is xcsf.XCSF (in a thread), control is policy.XCSFPolicy. Topics are
relative (namespace = worker) except /ceps/generation; services are private. README.md
lists parameters, topics and services."""
from __future__ import annotations

import array
import hashlib
import json
import os
import signal
import threading
import time
from collections import deque

import numpy as np
import rclpy
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Int64, String, UInt8MultiArray
from std_srvs.srv import SetBool, Trigger

from arm_sim_node import batch_protocol as bp
from arm_sim_node.dds import use_project_profile
from arm_sim_node.generation import Generation
from arm_sim_node.goal import subscribe_goal
from arm_sim_node.task import targets_from_xy

from . import population_file
from .gradient_endpoint import GradientEndpoint
from .params import PARAMS, declare_all, validate
from .policy import XCSFPolicy
from .variants import VariantTable
from .xcsf import XCSF

COUNTERS = ('commands', 'batch_answers', 'rejected_states', 'goals', 'rejected_goals', 'rejected_batches',
            'rejected_generations', 'rejected_params', 'no_population', 'file_errors')
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     reliability=ReliabilityPolicy.RELIABLE)


class XCSFPolicyNode(Node):
    def __init__(self, **kwargs):
        super().__init__('xcsf_policy', **kwargs)
        self.count = dict.fromkeys(COUNTERS, 0)
        self.p = self._declare()
        self.active = bool(self.p['start_active'])
        self.lock = threading.Lock()
        self.model: XCSF | None = None
        self.policy: XCSFPolicy | None = None
        self.variants = VariantTable()
        self.q_goal, self.training, self.train_thread = None, None, None
        self.population_digest: str | None = None  # of the last population from the topic
        self.latency = deque(maxlen=20000)
        self.dying = False          # die_at_iteration fired
        topics, services = MutuallyExclusiveCallbackGroup(), ReentrantCallbackGroup()
        self.pub_u = self.create_publisher(Float64MultiArray, 'arm/muscle_activation', 10)
        self.pub_bu = self.create_publisher(Float64MultiArray, 'arm/batch/muscle_activation', 10)
        self.pub_progress = self.create_publisher(String, 'xcsf_policy/progress', 10)
        self.pub_ready = self.create_publisher(Int64, 'xcsf_policy/generation_ready', LATCHED)
        sub = lambda t, m, cb, q=10: self.create_subscription(m, t, cb, q, callback_group=topics)  # noqa
        subscribe_goal(self, self.on_goal, callback_group=topics)   # latched and plain
        sub('arm/joint_states', JointState, self.on_state)
        sub('arm/batch/states', Float64MultiArray, self.on_batch_states, 100)
        sub('/ceps/generation', Float64MultiArray, self.on_generation, LATCHED)
        self.gradients = GradientEndpoint(self, topics)   # gradient generations only
        if self.p['population_topic']:   # a worker on a host without the ceps node's files
            try:
                sub(self.p['population_topic'], UInt8MultiArray, self.on_population, LATCHED)
            except Exception as e:   # rclpy's InvalidTopicNameException and kin
                self.count['rejected_params'] += 1
                self.get_logger().error(f"parameter population_topic "
                                        f"{self.p['population_topic']!r} not used: {e}")
        for name, typ, cb in (('~/active', SetBool, self.srv_active),
                              ('~/train', Trigger, self.srv_train),
                              ('~/learn', Trigger, self.srv_learn),
                              ('~/save', Trigger, self.srv_save),
                              ('~/load', Trigger, self.srv_load),
                              ('~/info', Trigger, self.srv_info)):
            self.create_service(typ, name, cb, callback_group=services)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        if self.p['population_file']:
            self._load(self.p['population_file'])
        self.get_logger().info(f"xcsf_policy ready (active={self.active}, population="
                               f"{'none' if self.model is None else self.model.pop.size})")

    # ------------------------------------------------------------ parameters
    def _declare(self) -> dict:
        values, errors = declare_all(self)
        for name, err in errors.items():
            self.count['rejected_params'] += 1
            self.get_logger().error(f"parameter {name}: {err}; using its default")
            values[name] = PARAMS[name].default
        return values

    def on_set_parameters(self, params) -> SetParametersResult:
        # rclpy hands array parameters over as array.array: the table checks lists
        new = {**self.p, **{p.name: list(p.value) if isinstance(p.value, array.array) else p.value
                            for p in params if p.name in PARAMS}}
        errors = validate(new, only=[p.name for p in params])
        if errors:
            self.count['rejected_params'] += 1
            reason = '; '.join(f"{k}: {v}" for k, v in errors.items())
            self.get_logger().error(f"parameters rejected: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        self.p = new
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------ population
    def _install(self, model: XCSF, origin: str) -> None:
        if model.n_in != 6 or model.n_out != 6:
            raise ValueError(f"{origin}: population maps {model.n_in} -> {model.n_out}, need 6 -> 6")
        with self.lock:
            self.model, self.policy = model, XCSFPolicy(model)
            self.variants.set_model(model)
        self.get_logger().info(f"population from {origin}: {model.pop.size} classifiers, "
                               f"D = {model.n_theta}")
        self._apply_generation()

    def _load(self, path: str) -> dict:
        try:
            self._install(population_file.load(path, 6, 6), path)
            return {'loaded': path, **self.model.info()}
        except (OSError, ValueError) as e:
            self.count['file_errors'] += 1
            self.get_logger().error(f"cannot load population: {e}")
            return {'error': str(e)}

    def on_population(self, msg: UInt8MultiArray) -> None:
        """A population file's bytes on population_topic: installed like a loaded file."""
        topic = self.p['population_topic']
        data = msg.data.tobytes() if hasattr(msg.data, 'tobytes') else bytes(msg.data)
        digest = hashlib.sha256(data).hexdigest()
        if digest == self.population_digest:   # the same file sent again: nothing to do
            return
        try:
            model = population_file.from_bytes(data, topic, 6, 6)
            self._install(model, f"{topic} ({len(data)} bytes, sha256 {digest[:12]})")
            self.population_digest = digest
        except ValueError as e:
            self.count['file_errors'] += 1
            self.get_logger().error(f"{topic}: population rejected: {e}")

    # ------------------------------------------------------------ single arm
    def on_goal(self, msg: PointStamped) -> None:
        try:
            if not (np.isfinite(msg.point.x) and np.isfinite(msg.point.y)):
                raise ValueError("goal must be finite")
            self.q_goal = targets_from_xy([[msg.point.x, msg.point.y]]).q[0]
            self.count['goals'] += 1
        except ValueError as e:
            self.count['rejected_goals'] += 1
            self.get_logger().error(f"arm/goal rejected: {e}")

    def on_state(self, msg: JointState) -> None:
        t_in = time.perf_counter()
        x = np.array([*msg.position[:2], *msg.velocity[:2]], dtype=float)
        if x.size != 4 or not np.all(np.isfinite(x)):
            self.count['rejected_states'] += 1
            self.get_logger().warning("arm/joint_states rejected: need 2 finite positions and "
                                      "velocities", throttle_duration_sec=1.0)
            return
        if not self.active or self.q_goal is None:
            return
        policy = self.policy
        if policy is None:
            self._no_population('arm/joint_states')
            return
        u = policy.actions(np.concatenate([self.q_goal, x])[None])[0]
        m = Float64MultiArray()
        m.data = array.array('d', u.tobytes())
        self.pub_u.publish(m)
        self.count['commands'] += 1
        self.latency.append(time.perf_counter() - t_in)

    def _no_population(self, what: str) -> None:
        self.count['no_population'] += 1
        self.get_logger().error(f"{what}: no population loaded (set population_file and call "
                                "~/load, or ~/train)", throttle_duration_sec=2.0)

    # ------------------------------------------------------------ batch mode
    def on_batch_states(self, msg: Float64MultiArray) -> None:
        if not self.active:     # another controller's batch (QOPS demonstrations): skip
            return
        try:
            tab = bp.from_msg(msg, bp.STATE_FIELDS)
        except ValueError as e:
            self.count['rejected_batches'] += 1
            self.get_logger().error(f"arm/batch/states rejected: {e}", throttle_duration_sec=1.0)
            return
        if len(tab) == 0 or self._fault_point():
            return
        with self.lock:
            policy = self.policy
            if policy is None:
                self._no_population('arm/batch/states')
                return
            try:
                if self.p['use_generation']:
                    u = policy.actions(tab[:, 2:8], *self.variants.lookup(tab[:, 0]))
                    self.gradients.record(tab, u)
                else:
                    u = policy.actions(tab[:, 2:8])
            except ValueError as e:
                self.count['rejected_batches'] += 1
                self.get_logger().error(f"arm/batch/states not answered: {e}",
                                        throttle_duration_sec=1.0)
                return
        self.pub_bu.publish(bp.to_msg(Float64MultiArray, np.column_stack([tab[:, :2], u])))
        self.count['batch_answers'] += 1

    def _fault_point(self) -> bool:
        """die_at_iteration (fault injection for tests): at the first batch states of that
        iteration the process SIGKILLs itself, at once (True: the states stay unanswered, so
        the share is unfinished for certain) or after die_delay_s (a timer; False)."""
        k, gen = self.p['die_at_iteration'], self.variants.generation
        if self.dying or not k or not self.p['use_generation'] or gen is None or \
                gen.iteration != k - 1:
            return False
        self.dying = True
        delay = float(self.p['die_delay_s'])
        self.get_logger().warning(f"fault injection: SIGKILL to this process at iteration {k}"
                                  f"{f' in {delay:g} s' if delay else ''} (die_at_iteration)")
        die = lambda: os.kill(os.getpid(), signal.SIGKILL)   # noqa: E731
        if delay > 0:
            self.create_timer(delay, die)
            return False
        die()
        return True

    def on_generation(self, msg: Float64MultiArray) -> None:
        try:
            gen = Generation.from_msg(msg)
        except ValueError as e:
            self.count['rejected_generations'] += 1
            self.get_logger().error(f"/ceps/generation rejected: {e}")
            return
        self.variants.pending = gen
        self._apply_generation()

    def _apply_generation(self) -> None:
        gen = self.variants.pending
        if gen is None:
            return
        if self.model is None:
            self._no_population('/ceps/generation')
            return
        with self.lock:
            err = self.variants.set_generation(gen)
            self.gradients.reset(None if err else gen)
        if err:
            self.count['rejected_generations'] += 1
            self.get_logger().error(f"/ceps/generation {gen.iteration} rejected: {err}")
            return
        self.pub_ready.publish(Int64(data=int(gen.iteration)))
        self.get_logger().info(f"generation {gen.iteration} loaded (N={gen.N}, M={gen.M})")
        self.gradients.answer_kept()   # a recorded generation: its kept episodes' gradients

    # ------------------------------------------------------------ services
    def srv_active(self, req, resp):
        self.active = bool(req.data)
        resp.success, resp.message = True, json.dumps({'active': self.active})
        self.get_logger().info('active' if self.active else 'inactive')
        return resp

    def srv_train(self, req, resp):
        from .training import start_training
        info = start_training(self)
        resp.success, resp.message = 'error' not in info, json.dumps(info)
        return resp

    def srv_learn(self, req, resp):
        from .training import start_learning
        info = start_learning(self)
        resp.success, resp.message = 'error' not in info, json.dumps(info)
        return resp

    def srv_save(self, req, resp):
        path, model = self.p['population_file'], self.model
        try:
            if model is None:
                raise ValueError("no population to save")
            if not path:
                raise ValueError("parameter population_file is empty")
            info = {'saved': str(population_file.save(model, path)), **model.info()}
        except (OSError, ValueError) as e:
            self.count['file_errors'] += 1
            self.get_logger().error(f"~/save failed: {e}")
            info = {'error': str(e)}
        resp.success, resp.message = 'error' not in info, json.dumps(info)
        return resp

    def srv_load(self, req, resp):
        path = self.p['population_file']
        info = self._load(path) if path else {'error': 'parameter population_file is empty'}
        resp.success, resp.message = 'error' not in info, json.dumps(info)
        return resp

    def srv_info(self, req, resp):
        lat = np.array(self.latency) * 1e3
        gen = self.variants.generation
        st = {**self.count, 'active': self.active, 'training': self.training,
              'population': None if self.model is None else self.model.info(),
              'use_generation': self.p['use_generation'],
              'generation': None if gen is None else gen.iteration,
              'gradient': {**self.gradients.count, 'seconds': self.gradients.seconds},
              'goal_q': None if self.q_goal is None else self.q_goal.tolist(),
              'step_ms': {'n': int(lat.size),
                          'p50': float(np.percentile(lat, 50)) if lat.size else None,
                          'p99': float(np.percentile(lat, 99)) if lat.size else None}}
        resp.success, resp.message = True, json.dumps(st)
        return resp


def main(args=None) -> None:
    use_project_profile()   # before rclpy.init: Fast DDS reads it at the first participant
    rclpy.init(args=args)
    node = None
    try:
        node = XCSFPolicyNode()
        # one executor thread: a MultiThreadedExecutor's dispatch loop kept ~30% of a core
        # busy while a worker thread predicted a batch (py-spy), a core numba's threads need;
        # training runs in its own thread, so services still answer between batches
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
