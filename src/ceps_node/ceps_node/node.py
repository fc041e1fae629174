"""The `ceps` node: runs a policy search whose episodes are played by worker processes.

Services: ~/start (Trigger: validate, then run in a thread), ~/stop (Trigger),
~/status (Trigger, JSON), ~/summary (Trigger, JSON of the finished run). Topics:
/ceps/generation and /ceps/population (out, TRANSIENT_LOCAL), ceps/progress (std_msgs/String
JSON); per worker see workers.py. Parameters: params.PARAMS. Outputs in output_dir:
population_ceps.npz (the best policy as an xcsf_policy_node population file), summary.json,
checkpoint.npz and beside it <checkpoint>.faults.json (fault counts of the run so far, over
restarts of this node: a restarted ceps resumes from the checkpoint and adds to them).
"""
from __future__ import annotations

import array
import faulthandler
import hashlib
import json
import signal
import threading
from pathlib import Path

import numpy as np
import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import String, UInt8MultiArray
from std_srvs.srv import Trigger

from arm_sim_node.dds import use_project_profile

from .params import PARAMS, checkpoint_path, declare_all, search_config, validate, worker_list
from .policies import load_population, save_population
from .search import (Cancelled, check_checkpoint, run_search, summary, target_set,
                     trial_targets)
from .workers import LATCHED, POPULATION_TOPIC, DistributedEvaluator, fault_counts


def faults_path(checkpoint: Path) -> Path:
    return checkpoint.with_name(checkpoint.stem + '.faults.json')


def add_faults(a: dict, b: dict) -> dict:
    """Fault counts a + b (numbers added key by key)."""
    return {k: a.get(k, 0) + b.get(k, 0) for k in {**a, **b}}


class CepsNode(Node):
    def __init__(self, **kwargs):
        super().__init__('ceps', **kwargs)
        self.p, errors = declare_all(self)
        for name, err in {**errors, **validate(self.p)}.items():
            self.get_logger().error(f"parameter {name}: {err}; using the default")
            self.p[name] = PARAMS[name].default
        self.group = ReentrantCallbackGroup()
        self.pub_progress = self.create_publisher(String, 'ceps/progress', 10)
        self.pub_population = self.create_publisher(UInt8MultiArray, POPULATION_TOPIC, LATCHED)
        self.published_digest: str | None = None
        for srv, cb in (('start', self.srv_start), ('stop', self.srv_stop),
                        ('status', self.srv_status), ('summary', self.srv_summary)):
            self.create_service(Trigger, f'~/{srv}', cb, callback_group=self.group)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.add_post_set_parameters_callback(
            lambda ps: self.p.update({q.name: q.value for q in ps if q.name in PARAMS}))
        self.thread: threading.Thread | None = None
        self.stop_event = threading.Event()
        self.state = {'state': 'idle', 'error': None, 'progress': None}
        self.result: dict | None = None
        self.evaluator: DistributedEvaluator | None = None
        self.prior_faults: dict = {}   # fault counts of this run before this node's start

    def on_set_parameters(self, params) -> SetParametersResult:
        if self.running:
            return SetParametersResult(successful=False, reason='a run is in progress')
        errors = validate({**self.p, **{q.name: q.value for q in params}},
                          only=[q.name for q in params])
        if errors:
            reason = '; '.join(f"{k}: {v}" for k, v in errors.items())
            self.get_logger().error(f"parameters rejected: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    @property
    def running(self) -> bool:
        return self.thread is not None and self.thread.is_alive()

    # ---------------------------------------------------------------- services
    def srv_start(self, req, resp):
        try:
            if self.running:
                raise ValueError('a run is already in progress')
            job = self.prepare()
        except (ValueError, OSError) as e:
            self.get_logger().error(f"start refused: {e}")
            resp.success, resp.message = False, json.dumps({'error': str(e)})
            return resp
        self.stop_event.clear()
        self.state = {'state': 'running', 'error': None, 'progress': None,
                      'workers': job['workers'], 'checkpoint': str(job['checkpoint']),
                      'resumed_from': job['resumed_from']}
        self.thread = threading.Thread(target=self.run, args=(job,), daemon=True)
        self.thread.start()
        resp.success = True
        resp.message = json.dumps({'started': True, 'D': int(job['theta0'].size),
                                   'workers': job['workers'], 'config': job['cfg'].to_json()})
        return resp

    def srv_stop(self, req, resp):
        self.stop_event.set()
        resp.success, resp.message = self.running, json.dumps({'stopping': self.running})
        return resp

    def faults(self) -> dict:
        """Fault counts of the run: those before a restart of this node plus this process's
        (worker_failures, worker_rejoins, requeued_shares, requeued_episodes,
        retried_shares, resumes)."""
        ev = self.evaluator
        return add_faults(self.prior_faults, fault_counts(ev.stats) if ev else {})

    def srv_status(self, req, resp):
        ev = self.evaluator
        resp.success = True
        resp.message = json.dumps({**self.state, 'stats': ev.stats if ev else None,
                                   'faults': self.faults()})
        return resp

    def srv_summary(self, req, resp):
        resp.success = self.result is not None
        resp.message = json.dumps(self.result if self.result else {'error': 'no finished run'})
        return resp

    # ---------------------------------------------------------------- the run
    def prepare(self) -> dict:
        """Everything checked before work starts; ValueError with a clear reason."""
        cfg = search_config(self.p)
        if not self.p['population_file']:
            raise ValueError('parameter population_file is empty')
        try:
            model, theta0 = load_population(self.p['population_file'])
        except FileNotFoundError as e:
            raise ValueError(f"population file missing: {e}") from e
        if self.p['publish_population']:
            self.publish_population(Path(self.p['population_file']))
        ck = checkpoint_path(self.p)
        prior, resumed = {}, None
        if self.p['resume'] and ck.exists():
            check_checkpoint(ck, cfg, theta0)
            resumed = _checkpoint_iteration(ck)
            try:
                prior = json.loads(faults_path(ck).read_text())
            except (OSError, ValueError):
                prior = {}
            prior = add_faults({k: v for k, v in prior.items() if isinstance(v, int)},
                               {'resumes': 1})
        q = trial_targets(cfg.M, target_set(self.p['targets']))
        if self.evaluator is None:  # links (and what they heard) persist across runs
            self.evaluator = DistributedEvaluator(self, q, None, 1.0, 1.0,
                                                  self.stop_event.is_set, self.group)
        self.evaluator.reset(q, worker_list(self.p), self.p['timeout_s'],
                             self.p['ready_timeout_s'],
                             {'horizon': int(cfg.H), 'noise_std': float(cfg.noise_std)}
                             if self.p['configure_workers'] else None, cfg.common_noise,
                             self.p['no_worker_timeout_s'])
        live = self.evaluator.wait_for_workers(5.0)
        if not live:
            named = worker_list(self.p)
            raise ValueError(f"no worker: none of {named} is up" if named else
                             'no worker: no namespace has both an arm_sim and an xcsf_policy node')
        self.prior_faults = prior
        return {'cfg': cfg, 'model': model, 'theta0': theta0,
                'workers': [lk.ns for lk in live], 'out': Path(self.p['output_dir']),
                'checkpoint': ck, 'resume': self.p['resume'], 'resumed_from': resumed}

    def publish_population(self, path: Path) -> None:
        """The population file's bytes on /ceps/population (latched), unless these very
        bytes are the last ones published: workers on other hosts load it from there."""
        data = path.read_bytes()
        digest = hashlib.sha256(data).hexdigest()
        if digest != self.published_digest:
            self.pub_population.publish(UInt8MultiArray(data=array.array('B', data)))
            self.published_digest = digest
            self.get_logger().info(f"population {path} published on {POPULATION_TOPIC} "
                                   f"({len(data)} bytes, sha256 {digest[:12]})")

    def progress(self, pr: dict) -> None:
        ev = self.evaluator
        faults = self.faults()
        pr = {**pr, 'workers': ev.stats['workers'] if ev else [],
              'requeued_episodes': faults.get('requeued_episodes', 0), 'faults': faults}
        self.state['progress'] = pr
        ck = self.state.get('checkpoint')
        if ck:   # beside the checkpoint just written: a restarted node adds to these
            try:
                faults_path(Path(ck)).write_text(json.dumps(faults))
            except OSError as e:
                self.get_logger().warning(f"fault counts not saved: {e}")
        self.pub_progress.publish(String(data=json.dumps(pr)))
        self.get_logger().info(
            f"iteration {pr['iteration']}/{pr['T']}: best J {pr['best_J']:.3f}, mean J "
            f"{pr['mean_J']:.3f} (mu: {pr['mu_J']}), {pr['episodes_per_s']:.0f} episodes/s on "
            f"{len(pr['workers'])} worker(s)")

    def selection_progress(self, pr: dict) -> None:
        """final 'select': one candidate played (on ~/progress, with no 'iteration' key)."""
        self.state['selection'] = pr
        self.pub_progress.publish(String(data=json.dumps(pr)))
        self.get_logger().info(
            f"selection {pr['selection']}/{pr['of']}: the policy of iteration "
            f"{pr['policy_iteration']} (J {pr['J_train']:.3f} on its draw): J "
            f"{pr['J_select']:.3f} on the selection draws, {pr['reached_select']:.0%} reached")

    def run(self, job: dict) -> None:
        cfg = job['cfg']
        if job['resume'] and job['checkpoint'].exists():
            self.get_logger().info(
                f"resuming from {job['checkpoint']}" + (
                    ": rebuilding the cma state by replaying its iterations (~1.2 s each "
                    "at D ~ 230k)" if cfg.optimizer == 'sep_cma' else ''))
        try:
            opt = run_search(cfg, job['theta0'], self.evaluator, checkpoint=job['checkpoint'],
                             resume=job['resume'], on_progress=self.progress,
                             should_stop=self.stop_event.is_set, model=job['model'],
                             on_select=self.selection_progress)
            out = job['out']
            out.mkdir(parents=True, exist_ok=True)
            pop = save_population(job['model'], opt.result_theta, out / 'population_ceps.npz')
            self.result = summary(opt, population_file=pop,
                                  workers=self.evaluator.stats, faults=self.faults())
            (out / 'summary.json').write_text(json.dumps(self.result, indent=1))
            self.state.update(state='done')
            stalled = (f" after {opt.iteration} iterations ({cfg.patience} without a new "
                       f"best)") if opt.stalled else ''
            self.get_logger().info(f"CEPS done{stalled}: best J {opt.best_J:.3f}; the {cfg.final} "
                                   f"policy saved to {pop}")
        except Cancelled as e:
            self.state.update(state='stopped', error=str(e))
            self.get_logger().warning(f"run stopped: {e} (checkpoint kept)")
        except Exception as e:  # the node keeps serving; the checkpoint allows a resume
            self.state.update(state='failed', error=f"{type(e).__name__}: {e}")
            self.get_logger().error(f"run failed: {type(e).__name__}: {e}")


def _checkpoint_iteration(path: Path) -> int | None:
    """The iteration a checkpoint resumes at (None if unreadable)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return int(z['iteration'])
    except (OSError, ValueError, KeyError):
        return None


def main(args=None) -> None:
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1`: thread stacks
    use_project_profile()   # before rclpy.init: Fast DDS reads it at the first participant
    rclpy.init(args=args)
    node = None
    try:
        node = CepsNode()
        ex = MultiThreadedExecutor(num_threads=2)
        ex.add_node(node)
        ex.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.stop_event.set()
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
