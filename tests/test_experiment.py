"""The whole pipeline, tiny: every node its own process, report.json by the schema, figures."""
import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from arm_sim_node import task
from ceps_node import report
from ceps_node.experiment_config import load_config
from qops_node.dataset import generate_demonstrations, load as load_demos
from qops_node.params import settings_from

TINY = """
experiment:
  ros__parameters:
    name: tiny
    workers: 2
    figure_targets: 4
    eval_repeats: 2          # two noise draws of every evaluation episode
    stage_timeout_s: 900.0
    demo_noise_std: 0.2      # exploratory learning demonstrations, 2 executions per plan
    demo_repeats: 2
/**/arm_sim:
  ros__parameters:
    mode: lockstep
    noise_std: 0.02
    horizon: 600
/**/qops:
  ros__parameters:
    horizon: 600
    durations: [90, 150, 240]
/**/xcsf_policy:
  ros__parameters:
    start_active: false
    train_iterations: 3000
    train_max_size: 300
    train_runs: 2
    progress_every: 1000
/**/ceps:
  ros__parameters:
    T: 2
    N: 3
    M: 121
    rho: 0.34
    final: mean              # the search's final mean is the +CEPS policy
    H: 600
"""


def test_config_errors_are_clear(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(TINY.replace('workers: 2', 'workers: 0'))
    with pytest.raises(ValueError, match='workers'):
        load_config(bad)
    bad.write_text(TINY.replace('demo_repeats: 2', 'demo_repeats: 0'))
    with pytest.raises(ValueError, match='demo_repeats'):
        load_config(bad)
    bad.write_text(TINY.replace('figure_targets', 'figure_target'))
    with pytest.raises(ValueError, match='unknown experiment settings'):
        load_config(bad)
    with pytest.raises(ValueError, match='not found'):
        load_config(tmp_path / 'missing.yaml')
    good = tmp_path / 'good.yaml'
    good.write_text(TINY)
    for item, why in (('ceps.T', 'SECTION.KEY=VALUE'), ('T=3', 'SECTION.KEY=VALUE'),
                      ('cep.T=3', 'unknown section'), ('ceps.Tt=3', 'no parameter'),
                      ('ceps.T=zero', 'must be a int'), ('ceps.N=1', r'in \[2'),
                      ('ceps.sigma0_sq=1e-5', 'write 1.0e-5'),
                      ('ceps.optimizer=adam', 'must be one of'),
                      ('xcsf_policy.support_radii=[0,0.2]', 'list of floats'),
                      ('xcsf_policy.support_radii=[-1.0]', r'floats in \[0.0'),
                      ('qops.durations=[]', 'non-empty list of ints'),
                      ('experiment.workers=0', 'workers'),
                      ('experiment.seeds=0', 'seeds must be'),
                      ('experiment.seeds=[1,1]', 'seeds must be'),
                      ('experiment.seeds=true', 'seeds must be'),
                      ('experiment.ceps_seeds=2', r'ceps_seeds must be in \[0, 1\]'),
                      ('experiment.nme=x', 'unknown experiment settings')):
        with pytest.raises(ValueError, match=why):
            load_config(good, overrides=[item])
    cfg = load_config(good, overrides=['ceps.optimizer=sep_cma', 'ceps.sigma0_sq=1.0e-5',
                                       'experiment.name=other', 'arm_sim.seed=4',
                                       'xcsf_policy.support_radii=[0.0,0.2]'])
    assert cfg.experiment.name == 'other' and cfg.node('ceps')['optimizer'] == 'sep_cma'
    assert cfg.node('ceps')['sigma0_sq'] == 1e-5 and cfg.node('ceps')['T'] == 2
    assert cfg.node('xcsf_policy')['support_radii'] == [0.0, 0.2]
    assert load_config(good).node('ceps').get('optimizer') is None     # the file is untouched
    written = load_config(cfg.params_file(tmp_path / 'out'))
    assert written.nodes == cfg.nodes and written.experiment == cfg.experiment
    assert load_config(good).params_file(tmp_path / 'out') == good.resolve()
    # an integer for a double parameter (rclpy would refuse it and the node use its default)
    # reaches the nodes as a float, from --set and from the file; a bad file value is refused
    assert load_config(good, overrides=['ceps.reached_weight=3']).node('ceps')['reached_weight'] \
        == 3.0
    ints = tmp_path / 'ints.yaml'
    ints.write_text(TINY.replace('ros__parameters:\n    T: 2', 'ros__parameters:\n    T: 2\n'
                                 '    reached_weight: 4', 1))
    as_float = load_config(ints)
    w = as_float.node('ceps')['reached_weight']
    assert w == 4.0 and isinstance(w, float)
    f = as_float.params_file(tmp_path / 'out_ints')
    assert f != ints.resolve() and load_config(f).node('ceps')['reached_weight'] == 4.0
    ints.write_text(TINY.replace('ros__parameters:\n    T: 2', 'ros__parameters:\n    T: 0', 1))
    with pytest.raises(ValueError, match=r'ceps.T must be in'):
        load_config(ints)
    rc = subprocess.run([sys.executable, '-m', 'ceps_node.experiment', '--config', str(tmp_path / 'x.yaml')],
                        capture_output=True, text=True, timeout=60)
    assert rc.returncode == 2 and 'not found' in rc.stderr
    rc = subprocess.run([sys.executable, '-m', 'ceps_node.experiment', '--config', str(good),
                         '--set', 'ceps.T=0'], capture_output=True, text=True, timeout=60)
    assert rc.returncode == 2 and 'ceps.T must be in' in rc.stderr
    rc = subprocess.run([sys.executable, '-m', 'ceps_node.experiment', '--config', str(good),
                         '--set', 'experiment.seeds=[3,4]'], capture_output=True, text=True,
                        timeout=60)
    assert rc.returncode == 2 and 'must start with xcsf_policy.train_seed 0' in rc.stderr


def test_tiny_pipeline_writes_a_valid_report(tmp_path):
    cfg = tmp_path / 'tiny.yaml'
    cfg.write_text(TINY)
    cmd = [sys.executable, '-m', 'ceps_node.experiment', '--config', str(cfg), '--results-dir', str(tmp_path)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=1500)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    out = tmp_path / 'tiny'
    rep = json.loads((out / 'report.json').read_text())
    report.validate_report(rep)
    assert rep['table1']['qops']['full']['reached'] > 0.9
    for row in ('qops', 'xcsf', 'ceps'):
        assert len(rep['per_target'][row]) == 121
    assert len(rep['ceps_history']) == 2
    (summ,) = (out / 'cache').glob('ceps-*/summary_mean.json')
    assert json.loads(summ.read_text())['final'] == 'mean'
    na = rep['noise_averaged']                     # draw 1 of 2 is Table 1's evaluation
    for row in ('xcsf', 'ceps'):
        assert na[row]['draws'] == 2
        assert na[row]['full']['per_draw'][0] == pytest.approx(rep['table1'][row]['full']['mean'])
    assert 'diff_vs_xcsf' in na['ceps']['full'] and 'noise draws' in (out / 'table1.md').read_text()
    assert all(rep['timings_s'][k] is not None and rep['timings_s'][k] > 0 for k in rep['timings_s'])
    for name in ('table1.md', 'fig4_workspace.png', 'fig5_trajectories.png', 'fig6_performance.png',
                 'ceps_curve.png', 'reaches.gif'):
        assert (out / name).stat().st_size > 0
    trajs = rep['trajectories']                    # the tuned policy's paths too (the GIF's)
    assert len(trajs['ceps_test']) == len(trajs['xcsf_test']) == len(trajs['qops_test']) == 4
    assert 'stopped 6 nodes' in run.stderr
    # the learning demonstrations at noise 0.2 x 2 repeats, the test set back at arm_sim's 0.02
    settings = settings_from({'durations': [90, 150, 240]})
    for which, targets, noise, repeats in (('learning', task.learning_targets(0), 0.2, 2),
                                           ('test', task.test_targets(), 0.02, 1)):
        (f,) = (out / 'cache').glob(f'demos_{which}-*.npz')
        ref = generate_demonstrations(targets, seed=0, noise_std=noise, settings=settings,
                                      horizon=600, repeats=repeats)
        np.testing.assert_array_equal(load_demos(f).J, ref.J)
    # the figures' trajectories: at most one state per step of their episodes
    for f in (out / 'cache').glob('eval_*.npz'):
        z = np.load(f)
        assert len(z['traj_ids']) > 0
        steps = z['steps'][0]                                        # draw 0's episodes
        assert all(0 < len(z[f'traj_{i}']) <= int(steps[i]) for i in z['traj_ids']), f.name
    # a rerun finds every stage in the cache and does no stage again (arm_sim's own noise
    # seed is in no stage's inputs: the nodes read it from results/tiny/config.yaml)
    again = subprocess.run(cmd + ['--set', 'arm_sim.seed=4'], capture_output=True, text=True,
                           timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    assert again.stdout.count('cached:') == 6 and ' ...' not in again.stdout
    assert load_config(out / 'config.yaml').node('arm_sim')['seed'] == 4
    assert json.loads((out / 'report.json').read_text())['config']['overrides'] == ['arm_sim.seed=4']
    assert 'experiment_wall_note' not in rep['timings_extra_s']      # the first run computed all
    note = json.loads((out / 'report.json').read_text())['timings_extra_s']['experiment_wall_note']
    assert note.startswith('this run only; 6 stages came from the cache')
    # the other final policy of the same search: read back from its checkpoint, no iteration
    best = subprocess.run(cmd + ['--set', 'ceps.final=best'], capture_output=True, text=True,
                          timeout=600)
    assert best.returncode == 0, best.stderr[-3000:]
    assert 'iteration 1/2' in run.stdout
    assert best.stdout.count('cached:') == 4 and 'iteration 1/2' not in best.stdout
    (summ_best,) = summ.parent.glob('summary_best.json')
    a, b = json.loads(summ.read_text()), json.loads(summ_best.read_text())
    assert (b['final'], b['curve'], b['seconds']) == ('best', a['curve'], a['seconds'])
    assert len(list((out / 'cache').glob('ceps-*'))) == 1
    rep_best = json.loads((out / 'report.json').read_text())
    assert rep_best['timings_s']['ceps_total'] == rep['timings_s']['ceps_total']
    # over two training seeds (pools of train_runs = 2: seeds 0 and 2), the search on the
    # first only: the first seed's stages come from the cache, the second's are computed
    two = subprocess.run(cmd + ['--set', 'experiment.seeds=2', '--set', 'experiment.ceps_seeds=1'],
                         capture_output=True, text=True, timeout=900)
    assert two.returncode == 0, two.stdout[-3000:] + two.stderr[-3000:]
    assert two.stdout.count('cached:') == 6 and 'XCSF training (train_seed 2) ...' in two.stdout
    rep2 = json.loads((out / 'report.json').read_text())
    os_ = rep2['over_seeds']
    assert os_['seeds'] == [0, 2] and os_['per_seed'][0] == rep2['table1'] == rep['table1']
    assert os_['search_s'] == [rep2['timings_s']['ceps_total'], None]   # seed 2: no search
    assert os_['per_seed_noise_averaged'][0] == rep2['noise_averaged']
    assert os_['per_seed'][1]['xcsf'] != os_['per_seed'][0]['xcsf'] and not os_['per_seed'][1]['ceps']
    for name in ('full', 'reduced'):
        means = [na['xcsf'][name]['mean'] for na in os_['per_seed_noise_averaged']]
        st = os_['xcsf'][name]
        assert st['mean'] == pytest.approx(np.mean(means)) and st['n'] == 2
        assert (st['min'], st['max']) == (min(means), max(means))
        assert st['sd'] == pytest.approx(np.std(means, ddof=1))
        ceps = os_['ceps'][name]
        assert ceps['n'] == 1 and ceps['sd'] is None
        assert ceps['diff_vs_xcsf']['mean'] == pytest.approx(
            rep2['noise_averaged']['ceps'][name]['mean'] - means[0])
        assert os_['qops'][name]['mean'] == rep2['table1']['qops'][name]['mean']
    md = (out / 'table1.md').read_text()
    assert os_['ceps']['seeds'] == [0] and 'Over XCSF training seeds [0, 2]' in md
    assert 'Policy search wall time per seed: seed 0 ' in md
    assert 'seed 2' not in md.split('wall time')[1]                 # seed 2 ran no search
    assert rep2['provenance']['machine']['cores'] >= 1 and 'sha' in rep2['provenance']['commit']
    assert not rep2['config']['file'].startswith('/')


def test_training_lines_name_runs_selection_and_support():
    from ceps_node.experiment import training_line
    assert training_line({'iteration': 10, 'iterations': 20, 'size': 3, 'mean_error': 0.1,
                          'run': 2, 'runs': 8}).startswith('run 2/8: 10/20 iterations')
    assert 'seeds [1]' in training_line({'selecting': True, 'seeds': [1], 'J': 2.0})
    assert training_line({'support': True, 'radius': 0.2, 'J': 7.5}) == \
        'support radius 0.2: J 7.50 on the workspace targets'
    done = {'done': True, 'kept_seeds': [1], 'candidates': 8, 'selection_J': 27.97,
            'support_scores': {'0.0': 1.7, '0.2': 7.7}, 'support_radius': 0.2}
    assert training_line(done) == 'kept seeds [1] of 8 (J 27.97); support radius 0.2'
    assert training_line({'done': True}) is None and training_line({'other': 1}) is None


def test_refuses_to_run_beside_a_system_of_the_same_names(start_node, tmp_path):
    """Another /ceps in this ROS domain would answer the pipeline's calls: refused, clearly."""
    start_node('ceps_node', 'ceps')
    probe = ("import time, rclpy; rclpy.init(); n = rclpy.create_node('probe'); end = time.time() + 90\n"
             "while ('ceps', '/') not in n.get_node_names_and_namespaces() and time.time() < end:\n"
             "    rclpy.spin_once(n, timeout_sec=0.1)\n"
             "print(('ceps', '/') in n.get_node_names_and_namespaces())")
    seen = subprocess.run([sys.executable, '-c', probe], capture_output=True, text=True, timeout=120)
    assert seen.stdout.strip() == 'True', seen.stderr[-2000:]
    cfg = tmp_path / 'tiny.yaml'
    cfg.write_text(TINY)
    run = subprocess.run([sys.executable, '-m', 'ceps_node.experiment', '--config', str(cfg),
                          '--results-dir', str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 1, run.stderr[-2000:]
    assert "nodes ['/ceps'] already run in ROS domain" in run.stderr
    assert 'ROS_DOMAIN_ID' in run.stderr and not (tmp_path / 'tiny' / 'report.json').exists()


def test_ctrl_c_stops_every_node_cleanly(tmp_path):
    """SIGINT mid-stage (a user's Ctrl-C): exit code 130 with a clear line, no traceback, and
    no launched node left running."""
    cfg = tmp_path / 'tiny.yaml'
    cfg.write_text(TINY)
    proc = subprocess.Popen([sys.executable, '-m', 'ceps_node.experiment', '--config', str(cfg),
                             '--results-dir', str(tmp_path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        for line in proc.stdout:              # interrupt once a stage is at work
            if line.rstrip().endswith(' ...'):
                break
        time.sleep(2.0)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err[-3000:]
    assert 'experiment interrupted: every node stopped' in err and 'Traceback' not in err
    pids = [int(p) for p in re.findall(r'\[launch\] started \S+ \(pid (\d+)\)', err)]
    assert pids
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
