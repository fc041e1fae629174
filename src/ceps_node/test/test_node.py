"""The ceps node as its own process, with real worker processes (arm_sim + xcsf_policy)."""
from __future__ import annotations

import importlib.util
import json
import os
import signal

import numpy as np
import pytest
import rclpy
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray, Int64
from std_srvs.srv import Trigger

from ceps_node.optimizers import CEPS, CEPSConfig
from ceps_node.policies import XCSFVariantPolicy, load_population
from ceps_node.search import (InProcessEvaluator, run_search, save_checkpoint, target_set,
                              trial_targets)
from ceps_node.workers import LATCHED
from tests.support import call_service, tiny_population, wait_for

SMALL = dict(T=2, N=4, M=3, H=150)
needs_policy_node = pytest.mark.skipif(
    importlib.util.find_spec('xcsf_policy_node.node') is None,
    reason='the xcsf_policy node (issue 4) has not landed yet')


@pytest.fixture(scope='module')
def population(tmp_path_factory):
    return tiny_population(tmp_path_factory.mktemp('pop') / 'tiny.npz')


@pytest.fixture
def client():
    if not rclpy.ok():
        rclpy.init()
    node = rclpy.create_node('ceps_test_client')
    yield node
    node.destroy_node()
    rclpy.try_shutdown()


def call(node, srv_type, name, req, timeout=20.0, idempotent=True):
    cli = node.create_client(srv_type, name)
    try:
        return call_service(cli, req, timeout, ready_timeout=timeout, idempotent=idempotent,
                            spin=lambda p: rclpy.spin_once(node, timeout_sec=p))
    finally:
        node.destroy_client(cli)


def trigger(node, name, timeout=20.0, idempotent=True):
    r = call(node, Trigger, name, Trigger.Request(), timeout, idempotent)
    return r.success, json.loads(r.message)


def set_params(node, target, **kw):
    req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                            for k, v in kw.items()])
    return call(node, SetParameters, f'{target}/set_parameters', req).results


def ceps_args(population, out, workers, **kw):
    p = {**SMALL, 'population_file': population, 'output_dir': str(out), **kw}
    args = ['--ros-args']
    for k, v in p.items():
        args += ['-p', f"{k}:={json.dumps(v) if isinstance(v, list) else v}"]
    args += ['-p', f"workers:={json.dumps(workers)}"]
    return args


def start_worker(start_node, ns, population):
    sim = start_node('arm_sim_node', 'arm_sim', '--ros-args', '-r', f'__ns:={ns}',
                     '-p', 'mode:=lockstep')
    pol = start_node('xcsf_policy_node', 'xcsf_policy', '--ros-args', '-r', f'__ns:={ns}',
                     '-p', 'use_generation:=true', '-p', f'population_file:={population}')
    return sim, pol


def expected(population, **kw):
    cfg = CEPSConfig(**{**SMALL, **kw})
    model, theta0 = load_population(population)
    ev = InProcessEvaluator(XCSFVariantPolicy(model), trial_targets(cfg.M, target_set('test')),
                            horizon=cfg.H, noise_std=cfg.noise_std)
    return run_search(cfg, theta0, ev, model=model)


def wait_done(client, timeout=60.0, proc=None):
    st = {}

    def done():
        nonlocal st
        _, st = trigger(client, '/ceps/status')
        return st['state'] in ('done', 'failed', 'stopped')
    ok = wait_for(done, timeout, period=0.3)
    if not ok and proc is not None:  # a hung run: the node's thread stacks go to its log
        os.kill(proc.proc.pid, signal.SIGUSR1)
        wait_for(lambda: False, 1.0)
    assert wait_for(done, timeout, period=0.3), json.dumps(st)
    return st


def test_bad_input_is_refused_before_work(start_node, client, population, tmp_path):
    ceps = start_node('ceps_node', 'ceps', *ceps_args(population, tmp_path, ['/nobody']))
    for kw in ({'optimizer': 'adam'}, {'N': 1}, {'M': 0}, {'rho': 2.0}):
        (res,) = set_params(client, '/ceps', **kw)
        assert not res.successful and res.reason, kw
    ok, msg = trigger(client, '/ceps/start', idempotent=False)
    assert not ok and 'no worker' in msg['error']
    (res,) = set_params(client, '/ceps', population_file=str(tmp_path / 'missing.npz'))
    assert res.successful
    ok, msg = trigger(client, '/ceps/start', idempotent=False)
    assert not ok and 'population file missing' in msg['error']
    (tmp_path / 'bad.npz').write_bytes(b'not a population')
    set_params(client, '/ceps', population_file=str(tmp_path / 'bad.npz'))
    ok, msg = trigger(client, '/ceps/start', idempotent=False)
    assert not ok and 'bad.npz' in msg['error']
    # a checkpoint of another run in the output directory: refused, not overwritten
    save_checkpoint(tmp_path / 'checkpoint.npz', CEPS(CEPSConfig(T=1, N=2, M=1), np.zeros(3)))
    set_params(client, '/ceps', population_file=population)
    ok, msg = trigger(client, '/ceps/start', idempotent=False)
    assert not ok and 'another configuration' in msg['error']
    ok, st = trigger(client, '/ceps/status')
    assert ok and st['state'] == 'idle' and ceps.alive()


@needs_policy_node
def test_small_run_through_processes_equals_in_process(start_node, client, population,
                                                       tmp_path):
    for ns in ('/w0', '/w1'):
        start_worker(start_node, ns, population)
    ceps = start_node('ceps_node', 'ceps', *ceps_args(population, tmp_path, ['/w0', '/w1']))
    progress = []
    client.create_subscription(__import__('std_msgs.msg').msg.String, '/ceps/progress',
                               lambda m: progress.append(json.loads(m.data)), 10)
    assert wait_for(lambda: call(client, Trigger, '/ceps/start', Trigger.Request(),
                                 idempotent=False).success,
                    30, period=1.0)
    st = wait_done(client, proc=ceps)
    assert st['state'] == 'done', st
    ok, summ = trigger(client, '/ceps/summary')
    ref = expected(population)
    assert ok and summ['iterations'] == 2
    assert np.allclose(summ['curve']['mean_J'], ref.history_J.mean(1), rtol=0, atol=1e-9)
    assert summ['best_J'] == pytest.approx(ref.best_J, abs=1e-9)
    assert (tmp_path / 'summary.json').exists() and (tmp_path / 'checkpoint.npz').exists()
    model, theta = load_population(summ['population_file'])
    assert np.allclose(theta, ref.best_theta)
    wait_for(lambda: len(progress) >= 2, 5, spin=lambda t: rclpy.spin_once(client, timeout_sec=t))
    assert [p['iteration'] for p in progress] == [1, 2]
    assert progress[1]['faults'] == {'worker_failures': 0, 'worker_rejoins': 0, 'requeued_shares': 0,
                                     'requeued_episodes': 0, 'retried_shares': 0}, \
        (st.get('stats') or {}).get('failed_workers')
    assert progress[1]['best_J'] >= progress[0]['best_J']


@needs_policy_node
@pytest.mark.parametrize('rule, final', [('line', 'mean'), ('distill', 'mean'),
                                         ('distill', 'select')])
def test_gradient_search_through_processes_equals_in_process(start_node, client, population,
                                                             tmp_path, rule, final):
    """optimizer gradient: each worker's policy node backpropagates through its share and
    publishes the gradients (distill: also plays each trial's own line and sends its
    states); the ceps node's steps equal the in-process search's (final select: its
    candidates' replay on the selection draws, through the workers, too)."""
    for ns in ('/w0', '/w1'):
        start_worker(start_node, ns, population)
    kw = dict(optimizer='gradient', step0=0.3, final=final, step_rule=rule)
    ceps = start_node('ceps_node', 'ceps', *ceps_args(population, tmp_path, ['/w0', '/w1'],
                                                      **kw))
    progress = []
    client.create_subscription(__import__('std_msgs.msg').msg.String, '/ceps/progress',
                               lambda m: progress.append(json.loads(m.data)), 10)
    assert wait_for(lambda: call(client, Trigger, '/ceps/start', Trigger.Request(),
                                 idempotent=False).success, 30, period=1.0)
    st = wait_done(client, proc=ceps)
    assert st['state'] == 'done', st
    ok, summ = trigger(client, '/ceps/summary')
    ref = expected(population, **kw)
    assert ok and summ['optimizer'] == 'gradient' and summ['iterations'] == 2
    # line: mu alone, then mu + 4 steps; distill: mu alone differentiated and 4 steps per
    # trial, then the scales of the distilled step (recorded), the winner differentiated from
    # the policy nodes' records (not played again), 4 steps
    assert summ['episodes'] == (6 if rule == 'line' else 1 + 4 + 4 + 4) * SMALL['M']
    assert np.allclose(summ['curve']['mean_J'], ref.history_J[:, 0], rtol=0, atol=1e-9)
    _, theta = load_population(summ['population_file'])
    assert np.allclose(theta, ref.result_theta, rtol=0, atol=1e-9)
    if final == 'select':
        sel = summ['selection']
        assert sel['chosen'] == ref.selection['chosen'] and len(sel['J_select']) >= 2
        assert np.allclose(sel['J_select'], ref.selection['J_select'], rtol=0, atol=1e-9)
        assert sel['episodes'] == len(sel['J_select']) * 5 * SMALL['M']
        K = len(sel['J_select'])
        wait_for(lambda: sum('selection' in p for p in progress) >= K, 5,
                 spin=lambda t: rclpy.spin_once(client, timeout_sec=t))
        assert [p['J_select'] for p in progress if 'selection' in p] == sel['J_select']
        assert st['selection']['selection'] == K
    else:
        assert np.allclose(theta, ref.mu, rtol=0, atol=1e-9)
        assert not np.allclose(theta, ref.theta0)
    recorded = 0
    for ns in ('/w0', '/w1'):
        ok, info = trigger(client, f'{ns}/xcsf_policy/info')
        assert info['gradient']['gradient_errors'] == 0
        assert info['gradient']['gradient_episodes'] > 0
        recorded += info['gradient']['recorded_episodes']
    assert recorded == (0 if rule == 'line' else SMALL['M'])   # every trial from a record


@needs_policy_node
def test_worker_killed_mid_iteration_same_result(start_node, client, population, tmp_path):
    w0 = start_worker(start_node, '/w0', population)
    sim1, pol1 = start_worker(start_node, '/w1', population)
    kw = dict(T=2, N=4, M=3, H=400)
    start_node('ceps_node', 'ceps', *ceps_args(population, tmp_path, ['/w0', '/w1'],
                                               timeout_s=30.0, **kw))
    ready = []
    client.create_subscription(Int64, '/w1/xcsf_policy/generation_ready',
                               lambda m: ready.append(m.data), LATCHED)
    assert wait_for(lambda: call(client, Trigger, '/ceps/start', Trigger.Request(),
                                 idempotent=False).success,
                    30, period=1.0)
    # iteration 1: w1 has the generation, its share is on the way: kill its sim
    assert wait_for(lambda: 1 in ready, 60, spin=lambda t: rclpy.spin_once(client, timeout_sec=t))
    sim1.kill()
    st = wait_done(client)
    assert st['state'] == 'done', st
    assert st['stats']['requeued_episodes'] > 0
    assert [f['worker'] for f in st['stats']['failed_workers']] == ['/w1']
    assert st['faults']['worker_failures'] == 1 and st['faults']['requeued_episodes'] > 0
    ok, summ = trigger(client, '/ceps/summary')
    ref = expected(population, **kw)
    assert np.allclose(summ['curve']['mean_J'], ref.history_J.mean(1), rtol=0, atol=1e-9)
    assert summ['best_J'] == pytest.approx(ref.best_J, abs=1e-9)


@needs_policy_node
def test_stop_and_resume_through_the_node(start_node, client, population, tmp_path):
    start_worker(start_node, '/w0', population)
    kw = dict(T=3, N=4, M=3, H=150)
    ceps = start_node('ceps_node', 'ceps', *ceps_args(population, tmp_path, ['/w0'], **kw))
    progress = []
    client.create_subscription(__import__('std_msgs.msg').msg.String, '/ceps/progress',
                               lambda m: progress.append(json.loads(m.data)), 10)
    assert wait_for(lambda: call(client, Trigger, '/ceps/start', Trigger.Request(),
                                 idempotent=False).success,
                    30, period=1.0)
    assert wait_for(lambda: len(progress) >= 1, 60,
                    spin=lambda t: rclpy.spin_once(client, timeout_sec=t))
    ok, _ = trigger(client, '/ceps/stop')
    st = wait_done(client, proc=ceps)
    assert st['state'] == 'stopped' and st['progress']['iteration'] < 3, st
    assert (tmp_path / 'checkpoint.npz').exists()
    ok, msg = trigger(client, '/ceps/start', idempotent=False)  # resume:=true: from the checkpoint
    assert ok, msg
    st = wait_done(client, proc=ceps)
    assert st['state'] == 'done', st
    ok, summ = trigger(client, '/ceps/summary')
    ref = expected(population, **kw)
    assert summ['iterations'] == 3
    assert np.allclose(summ['curve']['mean_J'], ref.history_J.mean(1), rtol=0, atol=1e-9)
    assert summ['best_J'] == pytest.approx(ref.best_J, abs=1e-9)


@needs_policy_node
def test_no_worker_left_stops_the_run_with_the_reason(start_node, client, population, tmp_path):
    sim, pol = start_worker(start_node, '/w0', population)
    kw = dict(T=30, N=4, M=3, H=400)   # far more iterations than the test lets it play
    start_node('ceps_node', 'ceps', *ceps_args(population, tmp_path, ['/w0'], timeout_s=30.0,
                                               no_worker_timeout_s=2.0, **kw))
    ready = []
    client.create_subscription(Int64, '/w0/xcsf_policy/generation_ready',
                               lambda m: ready.append(m.data), LATCHED)
    assert wait_for(lambda: call(client, Trigger, '/ceps/start', Trigger.Request(),
                                 idempotent=False).success, 30, period=1.0)
    # the reader keeps the last announcement only: iteration 1 may be gone when it spins
    assert wait_for(lambda: any(r >= 1 for r in ready), 60,
                    spin=lambda t: rclpy.spin_once(client, timeout_sec=t))
    sim.kill()
    pol.kill()
    st = wait_done(client, timeout=90)
    assert st['state'] == 'failed', st
    assert 'no worker left for no_worker_timeout_s = 2.0 s' in st['error'], st['error']
    assert st['faults']['worker_failures'] == 1 and st['faults']['requeued_episodes'] > 0
    assert (tmp_path / 'checkpoint.npz').exists()        # iteration 1 kept for a resume
