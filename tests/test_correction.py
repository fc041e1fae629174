"""The correction stage (DAgger) through the node processes, tiny: one round, the search from
its policy, its baseline."""
import json
import subprocess
import sys

import numpy as np
import pytest

from ceps_node import report
from qops_node.labels import subsample
from ceps_node.experiment_config import load_config
from qops_node.dataset import load as load_demos
from qops_node.labels import load_labels

TINY = """
experiment:
  ros__parameters:
    name: tiny_dagger
    workers: 1
    figure_targets: 2
    eval_repeats: 2
    run_ceps: false
    stage_timeout_s: 900.0
    dagger_rounds: 1
    dagger_targets: 4
    dagger_states: 10
    dagger_iterations: 1000
    dagger_val_targets: 3
    dagger_seed: 3
    dagger_tune: true        # the ceps node's search (here the gradient) from the DAgger policy
    wide_tune: true          # ... and from the wide_demos policy
    wide_learning_repeats: 3 # the wide_demos policy learns the learning targets' demos 3 times
/**/arm_sim:
  ros__parameters:
    mode: lockstep
    noise_std: 0.02
    horizon: 300
/**/qops:
  ros__parameters:
    horizon: 300
    durations: [90, 150]
    replan_durations: [40, 120]
    label_trajectory_stride: 10   # every 10th step of each label's plan joins the aggregate
/**/xcsf_policy:
  ros__parameters:
    start_active: false
    train_iterations: 2000
    train_max_size: 200
    progress_every: 1000
/**/ceps:
  ros__parameters:
    optimizer: gradient
    step_rule: line          # dagger.yaml's search
    w_close: 0.0
    final: best
    T: 2
    M: 30
    H: 300
"""


def test_dagger_settings_are_checked(tmp_path):
    f = tmp_path / 'c.yaml'
    f.write_text(TINY)
    assert load_config(f).experiment.dagger_states == 10
    for item, why in (('experiment.dagger_rounds=-1', r'dagger_rounds must be in \[0'),
                      ('experiment.dagger_states=0', 'dagger_states must be in'),
                      ('experiment.dagger_budget=0.5', 'dagger_budget must be a int'),
                      ('experiment.wide_demos=maybe', 'wide_demos must be a bool'),
                      ('experiment.wide_learning_repeats=0', 'wide_learning_repeats must be in'),
                      ('experiment.wide_demos=false', 'wide_tune needs experiment.wide_demos')):
        with pytest.raises(ValueError, match=why):
            load_config(f, overrides=[item])


def test_subsample_spreads_states_over_episodes():
    rec = {i: np.column_stack([np.full(20, i), np.arange(20), np.zeros((20, 6))]) for i in range(3)}
    rows = subsample(rec, np.arange(3), 7, np.random.default_rng(0))
    assert [int((rows[:, 0] == i).sum()) for i in range(3)] == [3, 2, 2]
    assert len(np.unique(rows[:, :2], axis=0)) == 7
    short = {0: rec[0][:2]}
    assert len(subsample(short, np.arange(1), 5, np.random.default_rng(0))) == 2


def test_one_correction_round_through_the_processes(tmp_path):
    cfg = tmp_path / 'tiny.yaml'
    cfg.write_text(TINY)
    cmd = [sys.executable, '-m', 'ceps_node.experiment', '--config', str(cfg),
           '--results-dir', str(tmp_path)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=1500)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    out = tmp_path / 'tiny_dagger'
    rep = json.loads((out / 'report.json').read_text())
    report.validate_report(rep)
    for row in ('dagger', 'wide_demos', 'dagger_tuned', 'wide_tuned'):
        assert set(rep['table1'][row]) == {'full', 'reduced'}
        assert len(rep['per_target'][row]) == 121
        assert rep['noise_averaged'][row]['draws'] == 2
    tuned = rep['noise_averaged']['dagger_tuned']['full']
    assert set(tuned) >= {'diff_vs_xcsf', 'diff_vs_dagger'}
    assert set(rep['noise_averaged']['wide_tuned']['full']) >= {'diff_vs_xcsf',
                                                                'diff_vs_wide_demos'}
    searches = list((out / 'cache').glob('ceps-*'))  # two: from the DAgger and wide policies
    assert len(searches) == 2
    for search in searches:
        summary = json.loads((search / 'summary_best.json').read_text())
        assert summary['optimizer'] == 'gradient' and summary['iterations'] == 2
    for extra in ('dagger_tune', 'wide_tune'):
        assert len(rep[extra]['history']) == 2 and rep[extra]['seconds'] > 0
    assert rep['timings_s']['ceps_total'] is None
    # the evaluations after a search are no gradient generation's episodes
    assert 'not differentiated' not in (out / 'logs' / 'w0.xcsf_policy.log').read_text()
    table = (out / 'table1.md').read_text()
    assert 'XCSF + DAgger + gradient vs XCSF + DAgger' in table
    assert 'XCSF, wide demos + gradient vs XCSF, wide demos' in table
    r0, r1 = rep['dagger_rounds']
    assert (r0['round'], r0['states'], r1['round']) == (0, 0, 1)
    assert 0 < r1['states'] <= 10 and r1['labelled_total'] > r1['states']    # + plan steps
    assert r1['plans'] == r1['states'] + r1['refused'] == 10      # a plan per state asked
    assert all(np.isfinite(r['val_J']) and r['seconds'] > 0 for r in (r0, r1))
    (d,) = (out / 'cache').glob('dagger-*')
    S, A = load_labels(d / 'labels_1.npz')
    assert len(S) == r1['labelled_total'] and np.all((A >= 0) & (A <= 1))
    (weighted,) = (out / 'cache').glob('demos_wide*-learning_x3.npz')
    (wide,) = set((out / 'cache').glob('demos_wide*.npz')) - {weighted}
    wide, weighted = load_demos(wide), load_demos(weighted)
    assert wide.n_episodes == 100 + r1['plans'] and weighted.n_episodes == 300 + r1['plans']
    np.testing.assert_array_equal(weighted.target_xy, np.concatenate(
        [wide.target_xy[:100], wide.target_xy[:100], wide.target_xy]))
    assert 'correction round 1: ' in run.stdout and 'XCSF + DAgger' in (out / 'table1.md').read_text()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    assert ' ...' not in again.stdout                     # every stage from the cache
    assert json.loads((out / 'report.json').read_text())['dagger_rounds'] == rep['dagger_rounds']
