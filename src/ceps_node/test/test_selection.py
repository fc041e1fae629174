"""`final: select`: the candidates a search keeps and their replay on fresh draws (no ROS)."""
from __future__ import annotations

import numpy as np
import pytest
from arm_sim_node.generation import Generation

from ceps_node.optimizers import CEPSConfig
from ceps_node.policies import XCSFVariantPolicy, load_population
from ceps_node.search import (InProcessEvaluator, load_checkpoint, run_search, save_checkpoint,
                              summary, target_set, trial_targets)
from ceps_node.selection import Candidates, selection_noise_seed
from tests.support import tiny_population


def test_candidates_keep_the_best_distinct_policies_one_per_iteration():
    c = Candidates(3)
    a, b, d, e = (np.full(4, float(v)) for v in range(4))
    c.offer(a, 1.0, 0)
    c.offer(b, 3.0, 1)
    c.offer(a, 2.0, 2)          # a kept mu again, a better draw: its J rises, its iteration stays
    assert c.iterations == [1, 0] and c.J == [3.0, 2.0]
    c.offer(d, 0.5, 3)
    c.offer(e, 0.7, 3)          # the same iteration, a better policy: it replaces d
    assert c.iterations == [1, 0, 3] and c.J == [3.0, 2.0, 0.7]
    assert np.array_equal(c.thetas[2], e)
    c.offer(d, 5.0, 4)          # the best now: the worst of the four drops out
    assert c.iterations == [4, 1, 0] and len(c) == 3
    back = Candidates(2)
    back.load_state(c.state_dict(4))  # fewer kept on reload: the best
    assert back.iterations == [4, 1] and np.array_equal(back.thetas[0], d)
    back.offer(d, 1.0, 9)       # known by its weights after the reload
    assert back.iterations == [4, 1] and back.J == [5.0, 3.0]


@pytest.fixture(scope='module')
def population(tmp_path_factory):
    return tiny_population(tmp_path_factory.mktemp('pop') / 'tiny.npz')


SMALL = dict(optimizer='gradient', step_rule='distill', T=3, M=6, H=120, step0=0.3, leak=0.1,
             select_candidates=3, select_draws=2)


def test_select_returns_the_best_candidate_on_fresh_draws(population, tmp_path):
    cfg = CEPSConfig(**SMALL, final='select')
    model, theta0 = load_population(population)
    ev = InProcessEvaluator(XCSFVariantPolicy(model), trial_targets(cfg.M, target_set('test')),
                            horizon=cfg.H, noise_std=cfg.noise_std)
    seen = []
    ck = tmp_path / 'ck.npz'
    opt = run_search(cfg, theta0, ev, checkpoint=ck, model=model, on_select=seen.append)
    sel = opt.selection
    K = len(opt.candidates)
    assert 2 <= K <= 3 and len(seen) == K and sel['episodes'] == K * 2 * cfg.M
    assert sel['J_train'] == sorted(sel['J_train'], reverse=True)
    assert sel['chosen'] == int(np.argmax(sel['J_select']))
    assert opt.best_J == sel['J_train'][0]       # 'best' is the first candidate
    theta = opt.result_theta
    assert np.array_equal(theta, opt.candidates.thetas[sel['chosen']])
    # each candidate's J is its own play on S draws of every trial, the same for all
    q = np.tile(ev.q_trials, (2, 1))
    for k, th in enumerate(opt.candidates.thetas):
        res = ev.results(Generation(0, len(q), [-1], th, [0.0]), selection_noise_seed(cfg.seed),
                         q_trials=q)
        assert res[:, 1].mean() == sel['J_select'][k]
        assert len(np.unique(res[:, 1])) > 1    # the draws differ
    assert summary(opt)['selection'] == sel
    # the same checkpoint read back: the search is not replayed, the same choice
    again = run_search(cfg, theta0, ev, checkpoint=ck, model=model)
    assert again.iteration == opt.iteration and again.selection == {**sel, 'seconds':
                                                                    again.selection['seconds']}
    # and a 'best' search's checkpoint can be asked for 'select'
    best = run_search(CEPSConfig(**SMALL, final='best'), theta0, ev, checkpoint=ck, model=model)
    assert best.selection is None and np.array_equal(best.result_theta, opt.best_theta)


def test_select_needs_the_candidates(population, tmp_path):
    cfg = CEPSConfig(**{**SMALL, 'T': 1}, final='select')
    model, theta0 = load_population(population)
    ev = InProcessEvaluator(XCSFVariantPolicy(model), trial_targets(cfg.M, target_set('test')),
                            horizon=cfg.H)
    ck = tmp_path / 'ck.npz'
    opt = run_search(CEPSConfig(**{**SMALL, 'T': 1}, final='best'), theta0, ev, checkpoint=ck,
                     model=model)
    opt.candidates = Candidates(3)       # as a checkpoint from before candidates were kept
    save_checkpoint(ck, opt)
    assert len(load_checkpoint(ck, cfg, theta0, model).candidates) == 0
    with pytest.raises(ValueError, match='kept no candidate'):
        run_search(cfg, theta0, ev, checkpoint=ck, model=model)
    with pytest.raises(RuntimeError, match='not been played'):
        load_checkpoint(ck, cfg, theta0, model).result_theta
    with pytest.raises(ValueError, match='plays trials'):
        run_search(CEPSConfig(T=1, N=2, M=1, final='select'), np.zeros(3),
                   lambda gen, seed: np.zeros(gen.N))


@pytest.mark.parametrize('bad', [dict(select_draws=0), dict(select_candidates=101),
                                 dict(select_draws=2.5), dict(final='pick')])
def test_bad_selection_settings_are_refused(bad):
    with pytest.raises(ValueError):
        CEPSConfig(**bad)
