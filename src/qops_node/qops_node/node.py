"""The qops node: QOPS as a controller on the arm topics, batch answers, demonstrations.

Thin: planning is planner.plan (in worker threads, never on the executor's topic thread),
control is controller.ArmController / BatchController, recording is controller.Recorder +
dataset.save (+ bag.write_bag). Topic names are relative (namespace = worker); services
are private (~/active, ~/plan_targets, ~/record_demonstrations, ~/stats). README.md lists
parameters, topics and services.
"""
from __future__ import annotations

import array
import json
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import rclpy
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.task import Future
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from arm_sim_node import batch_protocol as bp
from arm_sim_node.dds import use_project_profile
from arm_sim_node.goal import subscribe_goal
from arm_sim_node.plant import forward_kinematics, start_state
from arm_sim_node.realtime import normal_scheduling, set_fifo_priority
from arm_sim_node.task import TargetSet

from .bag import write_bag
from .controller import ArmController, BatchController, Recorder
from . import labels
from .dataset import save
from .params import PARAMS, declare_all, settings_from, targets_from, validate
from .planner import plan, save_plans

COUNTERS = ('states', 'commands', 'waits', 'idle', 'plans', 'plan_failures', 'rejected_states',
            'goals', 'rejected_goals', 'rejected_params', 'batch_answers', 'batch_rejected',
            'batch_planned_episodes', 'label_requests', 'label_rejected', 'labelled_states',
            'refused_states', 'request_resends')
REQUEST_RESEND_S = 5.0
"""Seconds without any batch states before ~/record_demonstrations sends its request again
(then twice as long, ...)."""


class Qops(Node):
    def __init__(self, **kwargs):
        super().__init__('qops', **kwargs)
        self.count = dict.fromkeys(COUNTERS, 0)
        self.p = self._declare()
        self.settings = settings_from(self.p)
        self.active = bool(self.p['start_active'])
        self.arm = ArmController(self.p['replan_deviation'])
        self.batch = BatchController(self.settings, self.p['horizon'])
        self.lock, self.batch_lock, self.record_lock = (threading.Lock(), threading.Lock(),
                                                        threading.Lock())
        # planning threads at normal priority even when the executor thread is SCHED_FIFO
        self.arm_pool = ThreadPoolExecutor(1, initializer=normal_scheduling)
        self.batch_pool = ThreadPoolExecutor(1, initializer=normal_scheduling)
        self.label_pool = ThreadPoolExecutor(1, initializer=normal_scheduling)
        self.priority_error = None   # why the OS refused rt_priority, if it did
        self._rt_thread = None   # the thread rt_priority applies to (main()'s executor thread)
        self.planning, self.latest, self.recorder = False, None, None
        self.pending = np.zeros(0, dtype=np.int64)   # batch ids with a plan job queued
        self.free_running, self._cmds_at_state = False, 0   # real-time simulator detected?
        self.u_last, self.t_cmd, self.plan_delay = np.zeros(6), -np.inf, 0.15
        self.arm_pool.submit(self._warm_up)
        self.latency = deque(maxlen=20000)   # state in -> command out [s], wall clock
        self.latency_cpu = deque(maxlen=20000)   # the same in this thread's CPU time [s]
        self.latency_pub = deque(maxlen=20000)   # of which in pub_u.publish [s], wall clock
        topics, self.services_cb = MutuallyExclusiveCallbackGroup(), ReentrantCallbackGroup()
        self.pub_u = self.create_publisher(Float64MultiArray, 'arm/muscle_activation', 10)
        self.pub_bu = self.create_publisher(Float64MultiArray, 'arm/batch/muscle_activation', 10)
        self.pub_req = self.create_publisher(Float64MultiArray, 'arm/batch/request', 10)
        self.pub_label = self.create_publisher(Float64MultiArray, '~/label/result', 10)
        self.pub_label_status = self.create_publisher(String, '~/label/status', 10)
        self.pub_label_traj = self.create_publisher(Float64MultiArray, '~/label/trajectories', 10)
        sub = lambda t, m, cb, q=10: self.create_subscription(m, t, cb, q, callback_group=topics)  # noqa
        subscribe_goal(self, self.on_goal, callback_group=topics)   # latched and plain
        sub('arm/joint_states', JointState, self.on_state, 1)   # newest state only: no lag
        sub('arm/batch/request', Float64MultiArray, self.on_batch_request)
        sub('arm/batch/states', Float64MultiArray, self.on_batch_states, 100)
        sub('arm/batch/result', Float64MultiArray, self.on_batch_result)
        sub('~/label/request', Float64MultiArray, self.on_label_request)
        for name, typ, cb in (('~/active', SetBool, self.srv_active),
                              ('~/plan_targets', Trigger, self.srv_plan_targets),
                              ('~/record_demonstrations', Trigger, self.srv_record),
                              ('~/stats', Trigger, self.srv_stats)):
            self.create_service(typ, name, cb, callback_group=self.services_cb)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.get_logger().info(f"qops ready (active={self.active}, durations="
                               f"{list(self.settings.durations)})")

    def claim_executor_thread(self) -> None:
        """The calling thread runs this node's callbacks (main()): rt_priority applies to it
        from now on. A node spun by someone else's executor leaves its threads alone."""
        self._rt_thread = threading.get_ident()
        self.set_priority()

    def set_priority(self) -> None:
        """The claimed executor thread (the state callback's), when it is the caller, to
        SCHED_FIFO rt_priority while the controller is active, to normal scheduling while
        it is not (an idle controller still takes the batch topics' tables: no claim on the
        cores then). A refusal is logged and kept for ~/stats; the node runs on as it was."""
        if threading.get_ident() != self._rt_thread:
            return
        priority = int(self.p['rt_priority'])
        self.priority_error = set_fifo_priority(priority if self.active else 0)
        if self.priority_error:
            self.get_logger().warning(f"rt_priority {priority}: {self.priority_error}; the "
                                      "controller runs at normal priority")

    def _declare(self) -> dict:
        values, errors = declare_all(self)
        for name, err in errors.items():   # bad start-up values: defaults
            self.count['rejected_params'] += 1
            self.get_logger().error(f"parameter {name}: {err}; using defaults")
            values = {n: s.default for n, s in PARAMS.items()}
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
        if 'rt_priority' in {p.name for p in params}:   # called in the executor thread
            self.set_priority()
        self.settings = settings_from(new)
        self.arm.replan_deviation = float(new['replan_deviation'])
        self.batch.settings, self.batch.horizon = self.settings, int(new['horizon'])
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------ single arm
    def on_goal(self, msg: PointStamped) -> None:
        try:
            with self.lock:
                self.arm.set_goal(msg.point.x, msg.point.y)
        except ValueError as e:
            self.count['rejected_goals'] += 1
            self.get_logger().error(f"arm/goal rejected: {e}")
            return
        self.count['goals'] += 1
        self.get_logger().info(f"goal ({msg.point.x:.4f}, {msg.point.y:.4f}) m")
        if self.latest is not None and self.active:
            self.control(*self.latest)
        elif self.active:   # no state yet: plan from the start posture for the next reset
            with self.lock:
                if not self.planning:
                    self.planning = True
                    self.arm_pool.submit(self._plan_arm, None, 0.0, 'new goal',
                                         self.arm.epoch, self.arm.goal_epoch, True)

    def on_state(self, msg: JointState) -> None:
        t_in = (time.perf_counter(), time.thread_time())
        x = np.array([*msg.position[:2], *msg.velocity[:2]], dtype=float)
        if x.size != 4 or not np.all(np.isfinite(x)):
            self.count['rejected_states'] += 1
            self.get_logger().warning(f"arm/joint_states rejected: need 2 finite positions and "
                                      f"velocities, got {list(msg.position)}, {list(msg.velocity)}",
                                      throttle_duration_sec=1.0)
            return
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        self.count['states'] += 1
        if self.latest is not None and stamp > self.latest[1] \
                and self.count['commands'] == self._cmds_at_state:
            self.free_running = True   # time advanced without a command from us: real time
        self.latest = (x, stamp)
        self._cmds_at_state = self.count['commands']
        if self.active:
            self.control(x, stamp, t_in)

    def control(self, x: np.ndarray, stamp: float, t_in: tuple | None = None) -> None:
        rt = self.p['sim_mode'] == 'realtime' or (self.p['sim_mode'] == 'auto'
                                                   and self.free_running)
        with self.lock:
            u, why = self.arm.update(x, stamp)
            if why is not None and not self.planning and self.arm.next is None:
                self.planning = True
                # real time: plan from where the arm will be when the plan is ready (it
                # follows the current plan's law meanwhile, or relaxes: zero activation)
                lead = int(round(self.plan_delay / 0.002)) if rt else 0
                x0 = self.arm.predict(x, stamp, lead, np.zeros(6)) if lead else x
                self.arm_pool.submit(self._plan_arm, x0, stamp + lead * 0.002, why,
                                     self.arm.epoch, self.arm.goal_epoch,
                                     self.arm.start_plan is None)
        if u is None and why is not None and rt:
            u = np.zeros(6)   # a running arm waiting for its plan: relax, do not hold
        if u is None:
            self.count['waits' if why else 'idle'] += 1
            return
        m = Float64MultiArray()
        m.data = array.array('d', u.tobytes())
        # counted before it is sent: the state it causes may reach on_state (executor
        # thread) before this thread (a plan's pool thread) gets the GIL back
        self.count['commands'] += 1
        t_pub = time.perf_counter()
        self.pub_u.publish(m)
        t_out = time.perf_counter()
        self.u_last, self.t_cmd = u, time.monotonic()
        if t_in is not None:
            self.latency.append(t_out - t_in[0])
            self.latency_cpu.append(time.thread_time() - t_in[1])
            self.latency_pub.append(t_out - t_pub)

    def _warm_up(self) -> None:
        """Load the compiled kernels before the first goal (seconds in a fresh process)."""
        t0 = time.perf_counter()
        plan(np.array([[0.0, 0.45]]), settings=self.settings, durations=(5,))
        self.get_logger().info(f"planner kernels ready in {time.perf_counter() - t0:.1f} s")

    def _plan_arm(self, x: np.ndarray | None, stamp: float, why: str, epoch: int,
                  goal_epoch: int, with_start: bool) -> None:
        """Plan from x (time `stamp`; None: no state known yet); for a new goal also from
        the start posture (one batch), kept for the next reset of the arm."""
        try:
            goal = self.arm.goal_xy
            t0 = time.perf_counter()
            x0 = start_state(1) if x is None else \
                np.vstack([x, start_state(1)]) if with_start else x[None]
            both = plan(np.repeat(goal[None], len(x0), 0), x0, self.settings)
            wall = time.perf_counter() - t0
            p = both.take([0])
            if with_start:
                with self.lock:
                    self.arm.set_start_plan(both.take([len(x0) - 1]), goal_epoch)
            self.plan_delay = 0.5 * self.plan_delay + 0.5 * (1.3 * wall + 0.01)
            self.count['plans'] += 1
            msg = f"planned ({why}): N={int(p.N[0])} steps in {wall:.2f} s"
            if not p.reached[0]:
                self.count['plan_failures'] += 1
                self.get_logger().warning(f"{msg}; the plan does not reach: {p.reasons[0]}")
            else:
                self.get_logger().info(f"{msg}, predicted J={p.J[0]:.2f}")
            with self.lock:   # not if the goal changed or the arm was reset meanwhile
                if self.arm.epoch == epoch and x is not None:
                    self.arm.set_plan(p, stamp)
        except Exception as e:  # a failed plan must not kill the worker
            self.count['plan_failures'] += 1
            self.get_logger().error(f"planning failed: {e!r}")
        finally:
            self.planning = False
        if self.latest is not None and self.active:   # lock-step: the arm waits for us
            self.control(*self.latest)

    # ------------------------------------------------------------ batch mode
    def _table(self, msg, fields, topic, min_fields=None):
        try:
            return bp.from_msg(msg, fields, min_fields)
        except ValueError as e:
            self.count['batch_rejected'] += 1
            self.get_logger().error(f"{topic} rejected: {e}", throttle_duration_sec=1.0)
            return None

    def on_batch_request(self, msg: Float64MultiArray) -> None:
        tab = self._table(msg, bp.REQUEST_FIELDS, 'arm/batch/request',
                          bp.REQUEST_MIN_FIELDS)
        if tab is not None and self.active:
            with self.batch_lock:
                new = self._to_plan(tab[:, 0])
            if new.any():   # plan early, from the start posture
                self.batch_pool.submit(self._plan_batch, tab[new, 0], tab[new, 2:4],
                                       start_state(int(new.sum())))

    def _to_plan(self, ids) -> np.ndarray:
        """Mask of ids with neither a plan nor a plan job; marks them pending (lock held)."""
        ids = np.asarray(ids, dtype=np.int64)
        new = self.batch.unknown(ids) & ~np.isin(ids, self.pending)
        self.pending = np.union1d(self.pending, ids[new])
        return new

    def _plan_batch(self, ids, q_targets, x0) -> None:
        try:
            t0 = time.perf_counter()
            p = plan(forward_kinematics(np.asarray(q_targets)), x0, self.settings)
            with self.batch_lock:
                self.batch.add(np.asarray(ids, dtype=np.int64), p)
                self.pending = np.setdiff1d(self.pending, ids)
            self.count['batch_planned_episodes'] += len(ids)
            bad = int((~p.reached).sum())
            self.get_logger().info(f"planned {len(ids)} batch episodes in "
                                   f"{time.perf_counter() - t0:.1f} s ({bad} not reaching)")
        except Exception as e:
            self.get_logger().error(f"batch planning failed: {e!r}")

    def on_batch_states(self, msg: Float64MultiArray) -> None:
        if not self.active:     # another controller's batch (CEPS: 0.8 MB a step): skip
            return
        tab = self._table(msg, bp.STATE_FIELDS, 'arm/batch/states')
        if tab is None or len(tab) == 0:
            return
        with self.batch_lock:
            unknown = self.batch.unknown(tab[:, 0].astype(np.int64))
            if not unknown.any() and not self.batch.needs_replan(tab):
                self._answer(tab)   # the fast path: a few microseconds per episode
                return
            unknown = self._to_plan(tab[:, 0])
        if unknown.any():
            self.batch_pool.submit(self._plan_batch, tab[unknown, 0], tab[unknown, 2:4],
                                   tab[unknown, 4:8])
        self.batch_pool.submit(self._answer_locked, tab)

    def _answer_locked(self, tab) -> None:
        try:
            with self.batch_lock:
                self._answer(tab)
        except Exception as e:
            self.get_logger().error(f"batch answer failed: {e!r}")

    def _answer(self, tab) -> None:
        cmd = self.batch.command(tab)
        if len(cmd) == 0:
            return
        self.pub_bu.publish(bp.to_msg(Float64MultiArray, cmd))
        self.count['batch_answers'] += 1
        if self.recorder is not None:
            self.recorder.add_step(tab, cmd)

    def on_batch_result(self, msg: Float64MultiArray) -> None:
        tab = self._table(msg, bp.RESULT_FIELDS, 'arm/batch/result')
        if tab is None:
            return
        with self.batch_lock:
            self.batch.forget(tab[:, 0].astype(np.int64))
            rec = self.recorder
            if rec is not None:
                rec.add_result(tab)
                if rec.done:
                    rec.event.set()

    # ------------------------------------------------------------ labels (DAgger)
    def on_label_request(self, msg: Float64MultiArray) -> None:
        """A table of states to label (labels.REQUEST_FIELDS): answered from the label
        thread on ~/label/result and ~/label/status; a malformed table only on the status."""
        try:
            tab = labels.request_table([(d.label, d.size, d.stride) for d in msg.layout.dim],
                                       msg.data)
        except ValueError as e:
            self.count['label_rejected'] += 1
            self.get_logger().error(f"~/label/request rejected: {e}")
            self.pub_label_status.publish(String(data=json.dumps({'error': str(e)})))
            return
        self.count['label_requests'] += 1
        self.label_pool.submit(self._label, tab.copy())

    def _label(self, tab: np.ndarray) -> None:
        try:
            res, traj, status = labels.answer(tab, self.settings,
                                              stride=int(self.p['label_trajectory_stride']))
        except Exception as e:  # a failed labelling must not kill the worker
            self.get_logger().error(f"labelling failed: {e!r}")
            self.pub_label_status.publish(String(data=json.dumps(
                {'error': repr(e), 'first': int(tab[0, 0]), 'last': int(tab[-1, 0])})))
            return
        self.count['labelled_states'] += status['labelled']
        self.count['refused_states'] += len(status['refused'])
        if len(traj):
            self.pub_label_traj.publish(bp.to_msg(Float64MultiArray, traj))
        self.pub_label.publish(bp.to_msg(Float64MultiArray, res))   # NaN u: refused rows
        self.pub_label_status.publish(String(data=json.dumps(status)))
        self.get_logger().info(f"labelled {status['labelled']}/{status['rows']} states in "
                               f"{status['label_s']:.1f} s ({len(status['refused'])} refused)")

    # ------------------------------------------------------------ services
    def srv_active(self, req, resp):
        self.active = bool(req.data)
        self.set_priority()   # the executor thread: real-time priority only while active
        resp.success, resp.message = True, json.dumps({'active': self.active})
        self.get_logger().info(f"{'active' if self.active else 'inactive'}")
        if self.active and self.latest is not None:   # lock-step: the arm waits for a command
            self.control(*self.latest)
        return resp

    async def srv_plan_targets(self, req, resp):
        return await self._off_executor(self._plan_targets, req, resp)

    async def srv_record(self, req, resp):
        return await self._off_executor(self._record_service, req, resp)

    async def _off_executor(self, work, req, resp):
        """Run a long service in its own thread and await it: the executor (one thread)
        goes on serving the topics it needs, e.g. the batch states of a recording."""
        fut = Future(executor=self.executor)
        fut.add_done_callback(lambda _: None)  # completing it then wakes the executor

        def run():
            normal_scheduling()   # started by the (maybe SCHED_FIFO) executor thread
            try:
                fut.set_result(work(req, resp))
            except BaseException as e:  # noqa: BLE001 -- handed to the awaiting service
                fut.set_exception(e)
        threading.Thread(target=run, daemon=True, name=work.__name__).start()
        return await fut

    def _plan_targets(self, req, resp):
        try:
            ts, t0 = targets_from(self.p), time.perf_counter()
            p = plan(ts.xy, settings=self.settings)
            wall = time.perf_counter() - t0
            path = save_plans(self.p['plans_file'], p, self.settings,
                              {'target_set': ts.name, 'plan_s': wall})
            info = {'file': str(path), 'targets': len(ts), 'reached': int(p.reached.sum()),
                    'J_mean': float(np.nanmean(p.J)) if p.reached.any() else None,
                    'plan_s': round(wall, 3), 'failures': [r for r in p.reasons if r]}
            resp.success = bool(p.reached.all())
        except (ValueError, OSError) as e:
            info, resp.success = {'error': str(e)}, False
        resp.message = json.dumps(info)
        return resp

    def _record_service(self, req, resp):
        try:
            if not self.record_lock.acquire(blocking=False):
                raise ValueError("a recording is already running")
            try:
                info = self.record()
            finally:
                self.recorder = None
                self.record_lock.release()
            resp.success = True
        except (ValueError, OSError, TimeoutError) as e:
            self.get_logger().error(f"recording failed: {e}")
            info, resp.success = {'error': str(e)}, False
        resp.message = json.dumps(info)
        return resp

    def record(self) -> dict:
        if not self.active:
            raise ValueError("qops is inactive: call ~/active true first (one controller only)")
        ts, t0 = targets_from(self.p), time.perf_counter()
        p = plan(ts.xy, settings=self.settings)
        R = int(self.p['record_repeats'])
        rows = np.tile(np.arange(len(ts)), R)      # episode id r * E + i: repeat r of target i
        ids, name = np.arange(len(rows)), ts.name
        self.get_logger().info(f"recording {len(ts)} '{name}' targets x {R}: planned in "
                               f"{time.perf_counter() - t0:.1f} s")
        ts = TargetSet(name, ts.q[rows], ts.xy[rows])
        rec = Recorder(ts, self.p['record_seed'], {
            'noise_keys': 'episode_keys(record_seed, episode id = repeat * targets + index)',
            'repeats': R, 'planner': self.settings.as_dict(), 'plan_durations': p.N.tolist(),
            'created_by': 'qops node ~/record_demonstrations (arm_sim batch topics)'},
            self.p['horizon'])
        with self.batch_lock:
            self.batch.add(ids, p.take(rows))
            self.recorder = rec
        end = time.monotonic() + float(self.p['record_timeout_s'])
        while self.pub_req.get_subscription_count() == 0:
            if time.monotonic() > end:
                raise TimeoutError("no simulator subscribes to arm/batch/request")
            time.sleep(0.05)
        req = bp.to_msg(Float64MultiArray,
                        np.column_stack([ids, np.full(len(ids), self.p['record_seed']), ts.q]))
        self.pub_req.publish(req)
        resend, wait = time.monotonic() + REQUEST_RESEND_S, REQUEST_RESEND_S
        while not rec.event.wait(2.0):
            if time.monotonic() > end:
                raise TimeoutError(f"recording timed out: {rec.n_done}/{len(ts)} episodes done")
            if rec.steps_seen == 0 and time.monotonic() > resend:
                # a request published just after matching can be lost (volatile): send it
                # again; a simulator that has it refuses the copy (a batch is running)
                self.pub_req.publish(req)
                self.count['request_resends'] += 1
                wait *= 2
                resend = time.monotonic() + wait
                self.get_logger().warning("no batch states yet: arm/batch/request sent again")
            self.get_logger().info(f"recording: step {rec.steps_seen}, {rec.n_done}/{len(ts)} "
                                   "episodes done")
        ds = rec.dataset()
        path = save(self.p['dataset_file'] or f"demos_{ts.name}.npz", ds)
        info = {'file': str(path), 'episodes': ds.n_episodes, 'steps': ds.n_steps,
                **ds.summary(), 'wall_s': round(time.perf_counter() - t0, 2)}
        if self.p['bag_dir']:
            info['bag'] = str(write_bag(self.p['bag_dir'], ds))
        self.get_logger().info(f"recorded: {json.dumps(info)}")
        return info

    def srv_stats(self, req, resp):
        pct = lambda d, q: float(np.percentile(d, q)) if d.size else None  # noqa: E731
        lat, cpu = np.array(self.latency) * 1e3, np.array(self.latency_cpu) * 1e3
        pub = np.array(self.latency_pub) * 1e3
        st = {**self.count, 'active': self.active, 'planning': self.planning,
              'free_running_sim': self.free_running, 'plan_delay_s': round(self.plan_delay, 3),
              'goal': None if self.arm.goal_xy is None else self.arm.goal_xy.tolist(),
              'reached': self.arm.reached, 'start_plan_ready': self.arm.start_plan is not None,
              'batch_groups': len(self.batch.groups),
              'rt_priority': int(self.p['rt_priority']), 'priority_error': self.priority_error,
              'step_ms': {'n': int(lat.size), 'p50': pct(lat, 50), 'p99': pct(lat, 99),
                          'cpu_p50': pct(cpu, 50), 'cpu_p99': pct(cpu, 99),
                          'publish_p50': pct(pub, 50), 'publish_p99': pct(pub, 99)}}
        resp.success, resp.message = True, json.dumps(st)
        return resp

    def destroy_node(self):
        self.arm_pool.shutdown(wait=False, cancel_futures=True)
        self.batch_pool.shutdown(wait=False, cancel_futures=True)
        self.label_pool.shutdown(wait=False, cancel_futures=True)
        return super().destroy_node()


def main(args=None) -> None:
    use_project_profile()   # before rclpy.init: Fast DDS reads it at the first participant
    rclpy.init(args=args)
    node = None
    try:
        node = Qops()
        # one executor thread (a MultiThreadedExecutor's dispatch loop costs the controller
        # ~30% of its step time); long services run in threads of their own
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        node.claim_executor_thread()   # this thread runs the callbacks
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
