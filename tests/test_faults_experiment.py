"""A lost process costs nothing (issue 21): the tiny pipeline, every node its own process,
with a worker process or the ceps node killed (SIGKILL) mid-search by the experiment's
fault injection; the launcher restarts it, the search goes on (a worker's share is
re-queued; a ceps node resumes from its checkpoint) and the report is the one of the
uninterrupted run, bit for bit, with the CEPS and with the gradient optimiser. The stages
before CEPS come from the uninterrupted run's cache, so each faulty run plays only the
search and the +CEPS evaluation."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from ceps_node.experiment_config import load_config
from ceps_node.faults import parse_kill

CONFIG = """
experiment:
  ros__parameters:
    name: faults
    workers: 2
    figure_targets: 2
    eval_repeats: 1
    stage_timeout_s: 600.0
    respawn_delay_s: 0.5
/**/arm_sim:
  ros__parameters:
    mode: lockstep
    horizon: 300
    # a killed policy respawns and is ready in ~2 s: with the default 2 s the sim's resend
    # could let the new process finish the share before the ceps node sees the restart (the
    # same result, but no re-queue to test); the restart is seen well within 20 s
    batch_resend_s: 20.0
/**/qops:
  ros__parameters:
    horizon: 300
    durations: [90, 150]
/**/xcsf_policy:
  ros__parameters:
    start_active: false
    train_iterations: 1500
    train_max_size: 200
    progress_every: 500
/**/ceps:
  ros__parameters:
    T: 2
    N: 4
    M: 60
    rho: 0.25
    H: 300
    timeout_s: 60.0
"""


GRADIENT = 'ceps.optimizer=gradient'


def run(cfg, results, *sets):
    cmd = [sys.executable, '-m', 'ceps_node.experiment', '--config', str(cfg),
           '--results-dir', str(results), *[a for s in sets for a in ('--set', s)]]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-4000:]
    return out


@pytest.fixture(scope='module')
def baseline(tmp_path_factory):
    """The uninterrupted run: (config file, its results/faults directory)."""
    root = tmp_path_factory.mktemp('faults')
    cfg = root / 'faults.yaml'
    cfg.write_text(CONFIG)
    run(cfg, root / 'base')
    return cfg, root / 'base' / 'faults'


def stages_before_search(base, results):
    """Copy the cached stages before CEPS of run directory base into results/faults/cache."""
    cache = results / 'faults' / 'cache'
    shutil.copytree(base / 'cache', cache, ignore=lambda d, names: [
        n for n in names if n.startswith(('ceps-', 'eval_ceps-'))])
    return cache


@pytest.fixture(scope='module')
def gradient_baseline(baseline):
    """The uninterrupted run with the gradient optimiser (issue 20: a lost worker is handled
    as for episodes), from the CEPS baseline's stages before the search."""
    cfg, base = baseline
    root = base.parent.parent / 'gradient'
    stages_before_search(base, root)
    run(cfg, root, GRADIENT)
    return cfg, root / 'faults'


def faulty(baseline, tmp_path, kill, *sets):
    """The same experiment (with sets) with experiment.kill = kill, from the baseline's
    cached stages before CEPS; returns (report, ceps summary, stdout+stderr)."""
    cfg, base = baseline
    cache = stages_before_search(base, tmp_path)
    out = run(cfg, tmp_path, *sets, f'experiment.kill={kill}')
    assert ' ...' in out.stdout and out.stdout.count('cached:') == 4   # CEPS and its eval ran
    rep = json.loads((tmp_path / 'faults' / 'report.json').read_text())
    (summ,) = cache.glob('ceps-*/summary_*.json')
    return rep, json.loads(summ.read_text()), out.stdout + out.stderr, cache


def assert_same_result(baseline, rep, summ, cache):
    _, base = baseline
    ref = json.loads((base / 'report.json').read_text())
    (ref_summ,) = (base / 'cache').glob('ceps-*/summary_*.json')
    ref_summ = json.loads(ref_summ.read_text())
    for key in ('table1', 'per_target', 'per_target_reached', 'ceps_history'):
        assert rep[key] == ref[key], key                      # bit for bit (JSON floats)
    for key in ('curve', 'best_J', 'best_iteration', 'iterations'):
        assert summ[key] == ref_summ[key], key
    (a,) = cache.glob('ceps-*/population_ceps_*.npz')     # the returned policy
    (b,) = (base / 'cache').glob('ceps-*/population_ceps_*.npz')
    a, b = np.load(a), np.load(b)
    for k in b.files:
        np.testing.assert_array_equal(a[k], b[k])


def test_kill_setting_errors_are_clear(baseline, tmp_path):
    cfg, _ = baseline
    for bad, why in (('/w1/xcsf@2', 'expected NODE@ITERATION'), ('/w2/arm_sim@1', 'no worker /w2'),
                     ('/ceps@3', r'outside 1\.\.2')):
        with pytest.raises(ValueError, match=why):
            load_config(cfg, overrides=[f'experiment.kill={bad}'])
    out = subprocess.run([sys.executable, '-m', 'ceps_node.experiment', '--config', str(cfg),
                          '--results-dir', str(tmp_path), '--set', 'experiment.kill=/ceps@0'],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and 'outside 1..2' in out.stderr
    assert parse_kill(load_config(cfg).experiment.kill, 2, 2) is None     # off by default


def test_baseline_has_no_faults(baseline):
    _, base = baseline
    rep = json.loads((base / 'report.json').read_text())
    assert rep['faults']['deaths'] == [] and rep['faults']['injected'] is None
    assert rep['faults']['search']['worker_failures'] == 0


def test_worker_killed_mid_iteration_same_report(baseline, tmp_path):
    rep, summ, log, cache = faulty(baseline, tmp_path, '/w1/xcsf_policy@2')
    assert_same_result(baseline, rep, summ, cache)
    f = rep['faults']
    assert f['injected'] == '/w1/xcsf_policy@2'
    assert f['deaths'] == [{'node': '/w1/xcsf_policy', 'code': -9}]
    assert f['search']['worker_failures'] >= 1 and f['search']['requeued_episodes'] > 0
    assert f['search']['requeued_shares'] >= 1
    assert 'fault injection' in log and 'restart 1 of 3' in log


def test_worker_killed_mid_gradient_iteration_same_report(gradient_baseline, tmp_path):
    """The gradient search with its defaults (the distill rule, final select): a share of
    iteration 2 (the distilled step's scales, mu differentiated, each trial's own line) is
    re-queued and played (and differentiated) again by the live worker."""
    rep, summ, log, cache = faulty(gradient_baseline, tmp_path, '/w1/xcsf_policy@2', GRADIENT)
    assert_same_result(gradient_baseline, rep, summ, cache)
    f = rep['faults']
    assert f['deaths'] == [{'node': '/w1/xcsf_policy', 'code': -9}]
    assert f['search']['worker_failures'] >= 1 and f['search']['requeued_episodes'] > 0
    assert rep['table1']['ceps'] != {}


def test_ceps_killed_mid_search_resumes_same_report(baseline, tmp_path):
    rep, summ, log, cache = faulty(baseline, tmp_path, '/ceps@2+1.0')
    assert_same_result(baseline, rep, summ, cache)
    f = rep['faults']
    assert f['deaths'] == [{'node': '/ceps', 'code': -9}]
    assert f['search']['resumes'] == 1
    assert 'search resumes from its checkpoint' in log
