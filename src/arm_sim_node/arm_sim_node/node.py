"""The arm_sim node: the simulated arm over topics and services (README.md of this package).

Thin: messages and parameters are translated into calls of sim_core (SingleArm,
BatchSession, served by batch_endpoint) and realtime (RealtimeLoop). Topic names are relative, so a namespace
(`--ros-args -r __ns:=/w0`) moves the whole worker; services are private (~/...).
"""
from __future__ import annotations

import json
import math
import sys
import threading
import time

import numpy as np
import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from .batch_endpoint import BatchEndpoint
from .dds import use_project_profile
from .marker_publisher import MarkerPublisher
from .goal import subscribe_goal
from .params import PARAMS, declare_all, validate
from .realtime import RealtimeLoop, set_fifo_priority
from .sim_core import EpisodeConfig, LatencyStats, SingleArm, validate_command

COUNTERS = ('steps', 'episodes', 'commands', 'rejected_commands', 'clipped_commands',
            'goals', 'rejected_goals', 'rejected_params', 'rejected_resets', 'watchdog_trips',
            'paused_commands', 'batch_requests', 'batch_rejected_requests', 'batch_steps',
            'batch_ignored_rows', 'batch_clipped_rows', 'batch_rejected_messages', 'batch_resends',
            'loop_errors')


class ArmSim(Node):
    def __init__(self, **kwargs):
        super().__init__('arm_sim', **kwargs)
        self.count = dict.fromkeys(COUNTERS, 0)
        self.p, errors = declare_all(self)
        for name, err in {**errors, **validate(self.p)}.items():   # bad start-up value: default
            self.count['rejected_params'] += 1
            self.get_logger().error(f"parameter {name}: {err}; using the default")
            for n in name.split(', '):
                self.p[n] = PARAMS[n].default
                self.set_parameters([Parameter(n, value=PARAMS[n].default)])
        self.arm = SingleArm()
        self.lock, self._pub_lock = threading.Lock(), threading.Lock()
        self.u_hold, self.last_cmd, self.watchdog_fired = np.zeros(6), time.monotonic(), False
        self.paused, self._warned = False, {}
        self.pub_js = self.create_publisher(JointState, 'arm/joint_states', 10)
        self._js = JointState(name=['shoulder', 'elbow'])
        self._js.header.frame_id = 'arm_base'
        self.pub_clock = self.create_publisher(Clock, 'clock', 10)
        self.pub_ep = self.create_publisher(String, 'arm/episode', 10)
        subscribe_goal(self, self.on_goal)   # latched and `ros2 topic pub` goals alike
        self.create_subscription(Float64MultiArray, 'arm/muscle_activation', self.on_command, 100)
        self.create_service(Trigger, '~/reset', self.srv_reset)
        self.create_service(SetBool, '~/run', self.srv_run)
        self.create_service(Trigger, '~/last_episode', self.srv_last_episode)
        self.create_service(Trigger, '~/stats', self.srv_stats)
        self.batch = BatchEndpoint(self)
        self.markers = MarkerPublisher(self, self.p['markers_rate_hz'])
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.add_post_set_parameters_callback(self.after_set_parameters)
        if math.isfinite(self.p['goal_x']) and math.isfinite(self.p['goal_y']):
            self.arm.set_goal(self.p['goal_x'], self.p['goal_y'])   # validated above
        self.stats = LatencyStats()
        self.loop = RealtimeLoop(self.realtime_step, self.p['rate_hz'], self.stats,
                                 on_error=self.on_loop_error, priority=self.p['rt_priority'])
        if self.p['mode'] == 'realtime':
            self.loop.start()
        self.publish_state()
        self.executor_priority_error = None
        self.get_logger().info(f"arm_sim ready: mode={self.p['mode']}, noise_std="
                               f"{self.p['noise_std']}, seed={self.p['seed']}")

    # ---------------------------------------------------------------- single arm
    def warn(self, kind: str, text: str, period_s: float = 1.0) -> None:
        """Log a bad input; the same kind at most once per period_s (inputs may flood)."""
        now = time.monotonic()
        if now - self._warned.get(kind, -math.inf) >= period_s:
            self._warned[kind] = now
            self.get_logger().warning(text)

    def cfg(self) -> EpisodeConfig:
        return EpisodeConfig(int(self.p['seed']), float(self.p['noise_std']), int(self.p['horizon']))

    def publish_state(self) -> None:
        with self.lock:
            x, steps = self.arm.x[0].tolist(), self.arm.sim_steps
        ns = steps * int(round(self.arm.params.dt * 1e9))   # exact integer sim time
        stamp = TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        with self._pub_lock:                                # one reused message
            js = self._js
            js.header.stamp, js.position, js.velocity = stamp, x[:2], x[2:]
            self.pub_js.publish(js)
            if self.pub_clock.get_subscription_count():  # nobody listening: skip the work
                self.pub_clock.publish(Clock(clock=stamp))

    def advance(self, u: np.ndarray) -> None:
        """One step of the live arm (lock held by nobody); publishes state and results."""
        with self.lock:
            res = self.arm.step(u)
            self.count['steps'] += 1
        self.publish_state()
        if res is not None:
            self.count['episodes'] += 1
            self.pub_ep.publish(String(data=json.dumps(res)))
            self.get_logger().info(f"episode {res['episode']} ended: J={res['J']:.3f} "
                                   f"reached={res['reached']} steps={res['steps']}")

    def realtime_step(self) -> None:
        wd = self.p['watchdog_s']
        if wd > 0 and not self.watchdog_fired and time.monotonic() - self.last_cmd > wd \
                and self.count['commands'] > 0:
            self.watchdog_fired, self.u_hold = True, np.zeros(6)
            self.count['watchdog_trips'] += 1
            self.get_logger().warning(f"no command for {wd} s: zero activation until the next one")
        self.advance(self.u_hold)

    def on_loop_error(self, e: BaseException) -> bool:
        if not rclpy.ok():
            return True
        self.count['loop_errors'] += 1
        self.get_logger().error(f"realtime step failed: {e!r}", throttle_duration_sec=1.0)
        return False

    def on_command(self, msg: Float64MultiArray) -> None:
        try:
            u, n_clip = validate_command(np.frombuffer(msg.data, dtype=np.float64)
                                         if len(msg.data) else [])
        except ValueError as e:
            self.count['rejected_commands'] += 1
            self.warn(str(e).split(':')[0], f"arm/muscle_activation rejected: {e}")
            return
        if n_clip:
            self.count['clipped_commands'] += 1
            self.warn('clip', f"arm/muscle_activation: {n_clip} values outside [0, 1] clipped")
        self.count['commands'] += 1
        if self.paused:
            self.count['paused_commands'] += 1
            return
        if self.p['mode'] == 'lockstep':
            self.advance(u)
        else:
            if self.watchdog_fired:
                self.get_logger().info("commands resumed")
            self.u_hold, self.last_cmd, self.watchdog_fired = u, time.monotonic(), False

    def on_goal(self, msg: PointStamped) -> None:
        try:
            if not math.isfinite(msg.point.z):
                raise ValueError(f"goal z must be finite, got {msg.point.z}")
            with self.lock:
                q = self.arm.set_goal(msg.point.x, msg.point.y)
        except ValueError as e:
            self.count['rejected_goals'] += 1
            self.get_logger().error(f"arm/goal rejected: {e}")
            return
        self.count['goals'] += 1
        self.get_logger().info(f"goal ({msg.point.x:.4f}, {msg.point.y:.4f}) m, q* = "
                               f"({q[0]:.4f}, {q[1]:.4f}) rad (used by the next reset)")

    def srv_reset(self, req, resp):
        try:
            with self.lock:
                info = self.arm.reset(self.cfg())
        except ValueError as e:
            self.count['rejected_resets'] += 1
            resp.success, resp.message = False, json.dumps({'error': str(e)})
            self.get_logger().error(f"reset refused: {e}")
            return resp
        self.publish_state()
        resp.success, resp.message = True, json.dumps(info)
        return resp

    def srv_run(self, req, resp):
        self.paused = not req.data
        if self.loop.alive:
            self.loop.resume() if req.data else self.loop.pause()
        resp.success, resp.message = True, json.dumps({'running': bool(req.data)})
        return resp

    def srv_last_episode(self, req, resp):
        with self.lock:
            last = self.arm.last_result
        resp.success = last is not None
        resp.message = json.dumps(last if last is not None else {'error': 'no episode has ended yet'})
        return resp

    def srv_stats(self, req, resp):
        with self.lock:
            st = {**self.count, 'mode': self.p['mode'], 'running': not self.paused,
                  'sim_time': self.arm.sim_time, 'in_episode': self.arm.in_episode,
                  'episode_t': self.arm.episode_t,
                  'goal': None if self.arm.goal_xy is None else self.arm.goal_xy.tolist(),
                  'batch_active': self.batch.active()}
        st['realtime'] = {**self.stats.summary(), 'loop_steps': self.loop.steps,
                          'dropped': self.loop.dropped, 'rt_priority': self.loop.priority,
                          'priority_error': self.loop.priority_error,
                          'executor_priority_error': self.executor_priority_error}
        resp.success, resp.message = True, json.dumps(st)
        return resp

    # ---------------------------------------------------------------- parameters
    def on_set_parameters(self, params) -> SetParametersResult:
        new = {**self.p, **{p.name: p.value for p in params if p.name in PARAMS}}
        errors = validate(new, only=[p.name for p in params])
        if errors:
            self.count['rejected_params'] += 1
            reason = '; '.join(f"{k}: {v}" for k, v in errors.items())
            self.get_logger().error(f"parameters rejected: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def after_set_parameters(self, params) -> None:
        for p in params:
            if p.name in PARAMS:
                self.p[p.name] = p.value
        names = {p.name for p in params}
        if 'rate_hz' in names:
            self.loop.set_rate(self.p['rate_hz'])
        if 'markers_rate_hz' in names:
            self.markers.set_rate(self.p['markers_rate_hz'])
        if 'rt_priority' in names:
            self.loop.priority = self.p['rt_priority']   # applies when the loop (re)starts
        if 'mode' in names:
            if self.p['mode'] == 'realtime':
                self.loop.start()
            else:
                self.loop.stop()
        if names & {'goal_x', 'goal_y'} and math.isfinite(self.p['goal_x']) \
                and math.isfinite(self.p['goal_y']):
            with self.lock:
                self.arm.set_goal(self.p['goal_x'], self.p['goal_y'])

    def destroy_node(self):
        self.loop.stop()
        return super().destroy_node()


def main(args=None) -> None:
    sys.setswitchinterval(5e-4)   # GIL hand-over to the real-time thread within 0.5 ms
    use_project_profile()   # before rclpy.init: Fast DDS reads it at the first participant
    rclpy.init(args=args)
    node = None
    try:
        node = ArmSim()
        prio = int(node.p['rt_priority'])
        if prio > 1 and node.p['mode'] == 'realtime':
            # the executor thread (light work in real time) just below the stepping
            # thread: a preempted GIL holder would otherwise stall the real-time loop
            node.executor_priority_error = set_fifo_priority(prio - 1)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
