"""report.json schema, Table 1 and figures, from a real (short) batch of plant episodes."""
import json

import numpy as np
import pytest

from arm_sim_node import episodes, task
from ceps_node import figures, report


@pytest.fixture(scope='module')
def sample_report():
    tt, lt = task.test_targets(), task.learning_targets()
    weak = episodes.run_episodes(lambda s, i: np.full((len(s), 6), 0.05), tt.q, horizon=50)
    strong = episodes.EpisodeResults(weak.J + 25.0, np.ones(121, bool), weak.steps, weak.final_distance)
    per_target = {'qops': {'J': strong.J, 'reached': strong.reached},
                  'xcsf': {'J': weak.J, 'reached': weak.reached}}
    traj = [{'xy': [[0.4, 0.4], [0.3, 0.3]], 'target': tt.xy[0].tolist(), 'reached': True}]
    return report.build_report({'name': 'unit'}, {'test_xy': tt.xy, 'learning_xy': lt.xy}, per_target,
                               {'qops_plan_per_trajectory': 0.3}, task.reduced_indices(tt).tolist(),
                               extra={'trajectories': {'qops_test': traj},
                                      'ceps_history': [{'best_J': 1.0, 'mean_J': 0.5}]})


def test_report_follows_schema_and_percentages(sample_report, tmp_path):
    path = report.write_report(sample_report, tmp_path)
    back = json.loads(path.read_text())
    report.validate_report(back)
    q, x = back['table1']['qops']['full'], back['table1']['xcsf']['full']
    assert q['reached'] == 1.0 and q['pct_qops'] == pytest.approx(100.0)
    assert x['pct_qops'] == pytest.approx(100 * x['mean'] / q['mean'])
    assert len(back['per_target']['qops']) == 121 and back['per_target']['ceps'] == []
    assert len(back['targets']['reduced']) == 13
    md = (tmp_path / 'table1.md').read_text()
    assert '| QOPS |' in md and '25.85 ± 7.5' in md and f"{q['mean']:.2f}" in md


@pytest.mark.parametrize('breakage', ['no_table1', 'short_per_target', 'nan_mean', 'bad_reduced'])
def test_validate_rejects_broken_reports(sample_report, breakage):
    bad = json.loads(json.dumps(sample_report))
    if breakage == 'no_table1':
        del bad['table1']
    elif breakage == 'short_per_target':
        bad['per_target']['qops'] = bad['per_target']['qops'][:10]
    elif breakage == 'nan_mean':
        bad['table1']['xcsf']['full']['mean'] = float('nan')
    else:
        bad['targets']['reduced'] = [500]
    with pytest.raises(ValueError, match='report.json'):
        report.validate_report(bad)


def test_figures_are_drawn_from_a_report(sample_report, tmp_path):
    paths = figures.draw_all(sample_report, tmp_path)
    names = {p.name for p in paths}
    assert names == {'fig4_workspace.png', 'fig5_trajectories.png', 'fig6_performance.png',
                     'ceps_curve.png', 'reaches.gif'}
    for p in paths:
        if p.suffix == '.png':
            assert p.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and p.stat().st_size > 10_000
        else:
            assert p.read_bytes()[:6] == b'GIF89a' and p.stat().st_size > 1_000


def test_noise_averaged_pairs_the_draws():
    red = [0, 1]
    base = np.array([[1.0, 3.0, 5.0], [2.0, 2.0, 2.0], [0.0, 0.0, 3.0]])    # (K=3 draws, n=3)
    better = base + np.array([[1.0], [2.0], [3.0]])
    reached = np.ones((3, 3), bool)
    na = report.noise_averaged({'xcsf': {'J': base, 'reached': reached},
                                'ceps': {'J': better, 'reached': reached & (base > 1)}}, red)
    assert na['xcsf']['draws'] == 3
    assert na['xcsf']['full']['per_draw'] == pytest.approx([3.0, 2.0, 1.0])
    assert na['xcsf']['reduced']['mean'] == pytest.approx(np.mean(base[:, red]))
    assert na['xcsf']['full']['se'] == pytest.approx(np.std([3, 2, 1], ddof=1) / np.sqrt(3))
    d = na['ceps']['full']['diff_vs_xcsf']
    assert d['mean'] == pytest.approx(2.0) and d['se'] == pytest.approx(np.std([1, 2, 3], ddof=1) / np.sqrt(3))
    assert na['ceps']['full']['reached'] == pytest.approx(np.mean(base > 1))
    assert 'diff_vs_xcsf' not in na['xcsf']['full']
    md = report._noise_averaged_markdown(na)
    assert any(line.startswith('| +CEPS |') and '+2.00 ± 0.58' in line for line in md)


def test_a_tuned_dagger_policy_is_paired_with_the_policy_it_started_from():
    J = np.array([[1.0, 3.0, 5.0], [2.0, 2.0, 2.0]])                       # (K=2 draws, n=3)
    ok = np.ones((2, 3), bool)
    na = report.noise_averaged({'xcsf': {'J': J, 'reached': ok},
                                'dagger': {'J': J + 1.0, 'reached': ok},
                                'dagger_tuned': {'J': J + 1.5, 'reached': ok}}, [0])
    assert na['dagger_tuned']['full']['diff_vs_xcsf']['mean'] == pytest.approx(1.5)
    assert na['dagger_tuned']['reduced']['diff_vs_dagger']['mean'] == pytest.approx(0.5)
    assert 'diff_vs_dagger' not in na['dagger']['full']
    names = report.row_names({'config': {'nodes': {'ceps': {'optimizer': 'gradient'}}}})
    md = report._noise_averaged_markdown(na, names)
    assert md[-1] == ('XCSF + DAgger + gradient vs XCSF + DAgger, the policy it started from '
                      '(paired): full set +0.50 ± 0.00, reduced set +0.50 ± 0.00.')


def test_the_search_row_names_its_optimizer(sample_report, tmp_path):
    assert report.row_names(sample_report)['ceps'] == '+CEPS'
    t = sample_report['table1']
    rep = {**sample_report, 'config': {'nodes': {'ceps': {'optimizer': 'sep_cma'}}},
           'table1': {**t, 'ceps': t['xcsf']}}
    assert report.optimizer_label(rep) == 'sep-CMA-ES'
    assert '| +sep-CMA-ES |' in report.table1_markdown(rep)
    rep['table1'] = {**t, 'ceps': {}}                 # no search from the XCSF policy
    assert '| +CEPS | n/a |' in report.table1_markdown(rep)


def test_over_seeds_summarises_the_seeds_noise_averaged_means(sample_report, tmp_path):
    red = sample_report['targets']['reduced']
    rng = np.random.default_rng(0)
    runs = []
    for seed, tuned in ((0, True), (8, True), (16, False)):
        rows = {'xcsf': {'J': rng.normal(size=(3, 121)), 'reached': rng.random((3, 121)) < 0.5}}
        if tuned:
            rows['ceps'] = {'J': rows['xcsf']['J'] + 1.0, 'reached': rows['xcsf']['reached']}
        per_target = {'qops': {'J': np.full(121, 20.0), 'reached': np.ones(121, bool)},
                      **{k: {'J': v['J'][0], 'reached': v['reached'][0]} for k, v in rows.items()}}
        runs.append({'seed': seed, 'table1': report.table1_of(per_target, red),
                     'noise_averaged': report.noise_averaged(rows, red)})
    os_ = report.over_seeds(runs)
    assert os_['seeds'] == [0, 8, 16] and os_['ceps']['seeds'] == [0, 8]
    for name in ('full', 'reduced'):
        x = [r['noise_averaged']['xcsf'][name]['mean'] for r in runs]
        st = os_['xcsf'][name]
        assert st['mean'] == pytest.approx(np.mean(x)) and st['sd'] == pytest.approx(np.std(x, ddof=1))
        assert (st['min'], st['max'], st['n']) == (min(x), max(x), 3)
        assert st['pct_qops'] == pytest.approx(100 * np.mean(x) / 20.0)
        assert os_['ceps'][name]['diff_vs_xcsf']['mean'] == pytest.approx(1.0)
        assert os_['qops'][name]['sd'] == 0.0
    rep = {**sample_report, 'over_seeds': os_}
    report.write_report(rep, tmp_path)
    assert 'Over XCSF training seeds [0, 8, 16]' in (tmp_path / 'table1.md').read_text()
