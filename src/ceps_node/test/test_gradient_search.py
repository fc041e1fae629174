"""The gradient optimiser: the local criterion, Adam on the real closed loop, checkpoints."""
from __future__ import annotations

import numpy as np
import pytest

from arm_sim_node.generation import Generation
from ceps_node.gradient_search import GradientAscent, admissible, combine, step_size
from ceps_node.optimizers import CEPSConfig
from ceps_node.policies import XCSFVariantPolicy, load_population
from ceps_node.search import InProcessEvaluator, run_search, target_set, trial_targets
from xcsf_policy_node.policy_gradient import EpisodeGradients
from tests.support import tiny_population

SMALL = dict(optimizer='gradient', T=4, M=4, H=120, lr=3e-3, step0=0.3)


@pytest.fixture(scope='module')
def population(tmp_path_factory):
    return tiny_population(tmp_path_factory.mktemp('pop') / 'tiny.npz')


def random_grads(E, size, rng):
    off, cls, grad = [0], [], []
    for _ in range(E):
        c = np.sort(rng.choice(size, rng.integers(1, 6), replace=False))
        cls.append(c)
        grad.append(rng.standard_normal((len(c), 2, 3)))
        off.append(off[-1] + len(c))
    return EpisodeGradients(rng.standard_normal(E), np.array(off), np.concatenate(cls),
                            np.concatenate(grad))


def test_protect_never_points_against_a_protected_episode():
    rng = np.random.default_rng(0)
    for trial in range(20):
        grads = random_grads(12, 8, rng)
        protect = rng.random(12) < 0.4
        g, info = combine(grads, 8, protect, passes=50)
        plain, _ = combine(grads, 8, None)
        assert np.allclose(plain, grads.total(8))
        for e in np.flatnonzero(protect):
            ge = np.zeros((8, 2, 3))
            np.add.at(ge, grads.cls[grads.off[e]:grads.off[e + 1]],
                      grads.grad[grads.off[e]:grads.off[e + 1]])
            assert g @ ge.ravel() >= -1e-9 * np.linalg.norm(ge) * np.linalg.norm(plain)
        assert info['protected'] == protect.sum()


def test_step_size_schedule():
    cfg = CEPSConfig(optimizer='gradient', T=10, lr=1e-3)
    assert step_size(cfg, 0) == pytest.approx(1e-3)
    assert step_size(cfg, 10) == pytest.approx(1e-4)
    assert step_size(cfg, 5) == pytest.approx(5.5e-4)


def evaluator(population, cfg):
    model, theta0 = load_population(population)
    return InProcessEvaluator(XCSFVariantPolicy(model), trial_targets(cfg.M, target_set('test')),
                              horizon=cfg.H, noise_std=cfg.noise_std), theta0


@pytest.mark.parametrize('rule', ['line', 'adam', 'distill'])
def test_search_checkpoint_resume_equals_uninterrupted(population, tmp_path, rule):
    cfg = CEPSConfig(**SMALL, step_rule=rule)
    ev, theta0 = evaluator(population, cfg)
    model = ev.policy.model
    ref = run_search(cfg, theta0, ev, model=model)
    assert isinstance(ref, GradientAscent) and ref.history_J.shape == (4, 1)
    assert not np.array_equal(ref.mu, theta0)
    ck = tmp_path / 'ck.npz'
    run_search(cfg, theta0, ev, checkpoint=ck, max_iterations=2, model=model)
    opt = run_search(cfg, theta0, ev, checkpoint=ck, model=model)
    assert np.array_equal(opt.mu, ref.mu) and np.array_equal(opt.history_J, ref.history_J)
    assert opt.best_J == ref.best_J and np.array_equal(opt.best_theta, ref.best_theta)
    assert ref.history_step.shape == (4,) and ref.history_step.any()
    with pytest.raises(RuntimeError, match='tell_gradient'):
        GradientAscent(cfg, theta0, model).tell_results(np.zeros((5, 5)))
    if rule == 'distill':
        with pytest.raises(ValueError, match='needs the population'):
            GradientAscent(cfg, theta0)


def test_distill_raises_J_on_the_closed_loop(population):
    """Two distill iterations on the tiny population: every trial's own line search finds a
    better step for some trials, and the distilled step beats mu on a later draw."""
    cfg = CEPSConfig(**{**SMALL, 'M': 8, 'T': 3}, step_rule='distill', leak=0.1)
    ev, theta0 = evaluator(population, cfg)
    opt = run_search(cfg, theta0, ev, model=ev.policy.model)
    assert opt.episodes == (1 + 4 + 2 * (4 + 4)) * 8   # the winner from its records
    assert opt.last['trials_moved'] > 0 and opt.last['trial_gain'] > 0
    assert opt.history_step[1:].any()            # a distilled step was taken
    assert opt.best_J > opt.history_J[0, 0]


def test_the_winner_from_its_records_is_the_replayed_search(population):
    """record_winner (default): the distill rule's first generation is recorded and its
    winner differentiated from the records; played again instead (False), the search is the
    same bit for bit, with M more episodes an iteration after the first."""
    from xcsf_policy_node.episode_records import KeptGeneration
    from xcsf_policy_node.policy_gradient import kept_gradients
    runs = {}
    for record in (True, False):
        cfg = CEPSConfig(**{**SMALL, 'M': 6, 'T': 3}, step_rule='distill', leak=0.1,
                         record_winner=record)
        ev, theta0 = evaluator(population, cfg)
        runs[record] = run_search(cfg, theta0, ev, model=ev.policy.model)
    a, b = runs[True], runs[False]
    assert np.array_equal(a.mu, b.mu) and np.array_equal(a.history_J, b.history_J)
    assert np.array_equal(a.history_step, b.history_step) and a.best_J == b.best_J
    assert b.episodes - a.episodes == 2 * 6
    assert CEPSConfig(optimizer='gradient').same_search(CEPSConfig(optimizer='gradient',
                                                                   record_winner=False))
    # on the wire: (1) asks to be recorded, (2) names its winner; a kept generation of
    # another iteration answers nothing
    cfg = CEPSConfig(**{**SMALL, 'M': 6, 'T': 3}, step_rule='distill')
    ev, theta0 = evaluator(population, cfg)
    opt = run_search(cfg, theta0, ev, model=ev.policy.model, max_iterations=1)
    first = opt.ask()
    assert first.record and first.recorded == -1 and not first.gradient
    opt.tell_results(ev.results(first, opt.noise_seed))
    second = Generation.from_fields(*opt.ask().to_fields())
    assert second.recorded == opt._winner and second.gradient and not second.record
    res, grads = kept_gradients(ev.policy.model, second, KeptGeneration())
    assert res.shape == (0, 5) and grads.episodes == 0 and grads.states.shape == (0, 6)
    res, grads = ev.gradient(second, opt.noise_seed)
    assert np.array_equal(res[:, 0], np.arange(6)) and grads.episodes == 6
    for bad in (dict(recorded=-2), dict(recorded=0, gradient=False),
                dict(recorded=1, gradient=True, seeds=np.zeros(2, np.int64)),
                dict(record=True, gradient=True)):
        kw = {'seeds': np.array([-1]), **bad}
        with pytest.raises(ValueError, match='record'):
            Generation(0, 3, kw.pop('seeds'), np.zeros(4), np.zeros(1), **kw)


def test_the_defaults_are_the_best_measured_search():
    """optimizer gradient alone: the distill rule, the closest approach, the misses whose line
    kept mu left out, the selected policy; final auto keeps the paper's 'best' for CEPS."""
    cfg = CEPSConfig(optimizer='gradient')
    assert (cfg.step_rule, cfg.w_close, cfg.missed_weight, cfg.final) == \
        ('distill', 1000.0, 0.0, 'select')
    assert CEPSConfig().final == 'best' and CEPSConfig(optimizer='sep_cma').final == 'best'
    assert CEPSConfig(optimizer='gradient', final='best').final == 'best'
    with pytest.raises(ValueError, match='needs the population'):
        GradientAscent(cfg, np.zeros(84))


def test_bad_gradient_settings_are_rejected():
    for kw in ({'lr': 0.0}, {'lr': float('nan')}, {'w_dist': -1.0}, {'w_close': -1.0},
               {'w_close': float('nan')}, {'criterion': 'none'},
               {'step_rule': 'newton'}, {'step0': 0.0}, {'decay': 1.5},
               {'protect_tol': -0.1}, {'protect_tol': float('inf')},
               {'leak': -0.1}, {'leak': 1.5}, {'reached_weight': 0.0}, {'missed_weight': -1.0},
               {'missed_weight': float('inf')},
               {'reached_weight': float('nan')}, {'step_min': 0.2}, {'step_min': -1.0},
               {'accept': 'median'}, {'step_rule': 'adam', 'accept': 'protect'}):
        with pytest.raises(ValueError):
            CEPSConfig(optimizer='gradient', **kw)


def test_gradient_and_line_generations_on_the_wire():
    from arm_sim_node.generation import Generation
    cfg = CEPSConfig(optimizer='gradient', step_rule='line', T=2, M=3, w_dist=2.5, decay=0.9,
                     noise_std=0.01, leak=0.1, w_close=300.0)
    opt = GradientAscent(cfg, np.linspace(0, 1, 84))
    gen = Generation.from_fields(*opt.ask().to_fields())
    assert gen.gradient and gen.N == 1
    assert (gen.w_dist, gen.decay, gen.noise_std, gen.leak, gen.w_close) == \
        (2.5, 0.9, 0.01, 0.1, 300.0)
    assert gen.steps is None and np.array_equal(gen.theta(0), opt.mu)
    grads = EpisodeGradients(np.zeros(3), np.array([0, 1, 2, 3]), np.array([0, 1, 1]),
                             np.ones((3, 7, 6)))
    results = np.column_stack([np.arange(3), np.zeros((3, 4))])
    opt.tell_gradient(results, grads)
    d = np.r_[np.ones(42), 2 * np.ones(42)]
    assert np.allclose(opt.direction, d / np.linalg.norm(d))
    line = Generation.from_fields(*opt.ask().to_fields())
    assert line.gradient and line.N == 5
    assert np.allclose(line.steps, 0.1 * np.array([0.0, 0.25, 0.5, 1.0, 2.0]))
    assert np.allclose(line.theta(4), opt.mu + 0.2 * opt.direction)
    assert np.array_equal(line.theta(0), opt.mu)
    with pytest.raises(ValueError, match='steps'):
        Generation(0, 3, np.zeros(2, np.int64), np.zeros(4), np.ones(4), steps=[1.0])


def test_trial_line_generation_on_the_wire():
    """A trial line: trial j's episodes play mu + steps_v dir_j, dir_j sparse over blocks."""
    from arm_sim_node.generation import Generation
    mu = np.linspace(0, 1, 12)
    dirs = (np.array([0, 1, 1, 3]), np.array([2, 0, 3]), np.arange(9.0).reshape(3, 3))
    gen = Generation(4, 3, np.zeros(2, np.int64), mu, np.zeros(1), gradient=True,
                     steps=[0.0, 0.5], trial_dirs=dirs)
    back = Generation.from_fields(*gen.to_fields())
    assert back.trial_dirs is not None and back.N == 2 and back.M == 3
    assert np.array_equal(back.trial_direction(0), np.r_[np.zeros(6), 0, 1, 2, np.zeros(3)])
    assert not back.trial_direction(1).any()
    assert np.array_equal(back.trial_direction(2), np.r_[3, 4, 5, np.zeros(6), 6, 7, 8])
    with pytest.raises(ValueError, match='one theta per variant and trial'):
        back.theta(0)
    for bad in [(np.array([0, 1, 3]), dirs[1], dirs[2]),           # M + 1 offsets
                (dirs[0], np.array([2, 0, 4]), dirs[2]),           # block past D / B
                (dirs[0], dirs[1], np.full((3, 3), np.nan))]:
        with pytest.raises(ValueError, match='trial direction'):
            Generation(0, 3, np.zeros(2, np.int64), mu, np.zeros(1), steps=[0.0, 1.0],
                       trial_dirs=bad)


def test_trial_line_directions_are_normalised_per_trial():
    """The trial line after mu: each trial's gradient scaled to norm 1; a trial without
    gradient rows (nothing matched) has no direction, the last one included."""
    M = 3
    cfg = CEPSConfig(optimizer='gradient', step_rule='distill', T=2, M=M, step0=0.1)
    opt = GradientAscent(cfg, np.zeros(84), model=object())   # the model serves the distill
    grads = EpisodeGradients(np.zeros(M), np.array([0, 2, 3, 3]), np.array([0, 1, 1]),
                             np.stack([np.ones((7, 6)), 2 * np.ones((7, 6)), np.ones((7, 6))]))
    first = opt.ask()
    assert first.states and Generation.from_fields(*first.to_fields()).states
    with pytest.raises(ValueError, match="needs the episodes' states"):
        opt.tell_gradient(line_results([[1.0, 2.0, 3.0]], [[0, 1, 0]], M), grads)
    grads.soff, grads.states = np.arange(0, 2 * M + 1, 2), np.zeros((2 * M, 6))
    opt.tell_gradient(line_results([[1.0, 2.0, 3.0]], [[0, 1, 0]], M), grads)
    line = Generation.from_fields(*opt.ask().to_fields())   # a = 0 is mu's own episode
    assert line.trial_dirs is not None and np.allclose(line.steps, [.025, .05, .1, .2])
    d0 = np.r_[np.ones(42), 2 * np.ones(42)]
    assert np.allclose(line.trial_direction(0), d0 / np.linalg.norm(d0))
    assert np.allclose(line.trial_direction(1), np.r_[np.zeros(42), np.ones(42)] / np.sqrt(42))
    assert not line.trial_direction(2).any() and opt.iteration == 0


def test_admissible_steps_keep_what_mu_reached():
    J = np.array([[20.0, -5.0, 10.0], [19.5, 30.0, 10.0], [25.0, 40.0, 3.0], [10.0, 1.0, 30.0]])
    reached = np.array([[1, 0, 1], [1, 1, 1], [1, 1, 1], [0, 1, 1]], bool)
    # mu reached trials 0 and 2 (mean 15); row 1: 14.75 (-0.25); row 2: 14.0 (-1.0);
    # row 3: 20.0 (+5, though it loses trial 0); trial 1, unreached by mu, is free
    assert admissible(J, reached, 0.0).tolist() == [True, False, False, True]
    assert admissible(J, reached, 0.5).tolist() == [True, True, False, True]
    assert admissible(J, reached, 1.0).tolist() == [True, True, True, True]
    assert admissible(J, np.zeros_like(reached), 0.0).all()   # nothing to protect


def line_results(J, reached, M):
    N = len(J)
    ids = np.arange(N * M)
    return np.column_stack([ids, np.ravel(J), np.ravel(reached), np.full(N * M, 10.0),
                            np.zeros(N * M)])


@pytest.mark.parametrize('accept, winner', [('protect', 1), ('mean', 4)])
def test_line_step_accepted_by_criterion(accept, winner):
    """The longest step has the best mean J but loses a target mu reached: accept 'protect'
    takes the best admissible step, 'mean' the best mean."""
    M = 2
    cfg = CEPSConfig(optimizer='gradient', step_rule='line', T=3, M=M, accept=accept)
    opt = GradientAscent(cfg, np.linspace(0, 1, 84))
    ones = EpisodeGradients(np.zeros(M), np.arange(M + 1), np.zeros(M, np.int64),
                            np.ones((M, 7, 6)))
    opt.tell_gradient(line_results([[20.0, -5.0]], [[1, 0]], M), ones)
    line = opt.ask()
    J = [[20.0, -5.0], [21.0, -4.0], [19.0, -4.0], [15.0, 1.0], [-10.0, 40.0]]
    reached = [[1, 0], [1, 0], [1, 0], [1, 1], [0, 1]]     # trial 0 (mu reached): 21 > 20
    N = len(J)
    grads = EpisodeGradients(np.zeros(N * M), np.arange(N * M + 1), np.zeros(N * M, np.int64),
                             np.ones((N * M, 7, 6)))
    opt.tell_gradient(line_results(J, reached, M), grads)
    assert np.array_equal(opt.mu, line.theta(winner))
    assert opt.last['step'] == line.steps[winner]
    assert opt.last['admissible'] == ([True, True, False, False, False]
                                      if accept == 'protect' else [True] * N)
    assert np.array_equal(opt.best_theta, line.theta(winner))   # best so far: admissible


@pytest.mark.parametrize('accept, winner', [('protect', 1), ('mean', 3)])
def test_distill_scale_accepted_by_criterion(population, accept, winner):
    """The distill rule's played-only generation (mu + c Delta, c in 0, 0.5, 1, 2) is told
    per episode: the largest scale has the best mean J but loses a trial mu reached; accept
    'protect' takes the best admissible scale, 'mean' the best mean."""
    M = 2
    cfg = CEPSConfig(optimizer='gradient', T=3, M=M, step_rule='distill', accept=accept)
    model, theta0 = load_population(population)
    opt = GradientAscent(cfg, theta0, model)
    opt.direction = np.full(theta0.size, 1e-3)   # as after a first iteration's distilled step
    gen = opt.ask()
    assert not gen.gradient and list(gen.steps) == [0.0, 0.5, 1.0, 2.0]
    J = [[20.0, -5.0], [21.0, -4.0], [19.0, -4.0], [-10.0, 40.0]]
    reached = [[1, 0], [1, 0], [1, 0], [0, 1]]
    with pytest.raises(ValueError, match='in order'):
        opt.tell_results(line_results(J, reached, M)[::-1])
    opt.tell_results(line_results(J, reached, M))
    assert np.array_equal(opt.mu, gen.theta(winner)) and opt.last['step'] == gen.steps[winner]
    assert opt.last['admissible'] == ([True, True, False, False] if accept == 'protect'
                                      else [True] * 4)
    assert np.array_equal(opt.best_theta, gen.theta(winner))
    assert opt.ask().gradient                  # next: mu differentiated


def test_step_length_never_drops_below_step_min():
    M = 2
    cfg = CEPSConfig(optimizer='gradient', step_rule='line', T=4, M=M, step0=0.1, step_min=0.02)
    opt = GradientAscent(cfg, np.linspace(0, 1, 84))
    for it in range(3):                  # mu wins every line: s / 4, floored
        gen = opt.ask()
        grads = EpisodeGradients(np.zeros(gen.N * M), np.arange(gen.N * M + 1),
                                 np.zeros(gen.N * M, np.int64), np.ones((gen.N * M, 7, 6)))
        J = np.full((gen.N, M), -1.0)
        J[0] = 0.0
        opt.tell_gradient(line_results(J, np.zeros((gen.N, M)), M), grads)
    assert opt.s == 0.02


def test_reached_weight_weighs_the_states_of_the_trials_mu_reached(population, monkeypatch):
    """The distillation gets weight reached_weight on the rows of the trials mu reached on
    the iteration's draw, 1 on the others; at 1 it gets no weights at all (the plain fit)."""
    import xcsf_policy_node.distill as distill_module
    seen, plain = [], distill_module.distill

    def spy(model, states, trial, dirs, scale, **kw):
        seen.append((trial, kw.get('weight')))
        return plain(model, states, trial, dirs, scale, **kw)

    monkeypatch.setattr(distill_module, 'distill', spy)
    for w in (1.0, 7.0):
        cfg = CEPSConfig(**{**SMALL, 'M': 8, 'T': 1, 'H': 400}, step_rule='distill',
                         reached_weight=w)
        ev, theta0 = evaluator(population, cfg)
        opt = run_search(cfg, theta0, ev, model=ev.policy.model)
    (t1, w1), (t7, w7) = seen
    assert w1 is None and np.array_equal(t1, t7)
    assert set(np.unique(w7)) <= {1.0, 7.0}
    reached = opt.last['reached'] * cfg.M                # trials mu reached on the draw
    assert reached > 0 and len(np.unique(t7[w7 == 7.0])) == round(reached)
    per_trial = [np.unique(w7[t7 == j]) for j in np.unique(t7)]
    assert all(len(u) == 1 for u in per_trial)           # one weight per trial


def test_missed_weight_weighs_the_misses_whose_line_kept_mu():
    """A trial mu missed whose line kept mu (variant 0) weighs missed_weight, one mu reached
    reached_weight, a miss that moved 1."""
    from ceps_node.gradient_search import trial_weights
    best = np.array([0, 2, 0, 1, 0])
    reached = np.array([True, True, False, False, False])
    assert trial_weights(best, reached).tolist() == [1, 1, 1, 1, 1]
    assert trial_weights(best, reached, 3.0, 0.0).tolist() == [3, 3, 0, 1, 0]
    assert trial_weights(best, reached, 1.0, 0.5).tolist() == [1, 1, 0.5, 1, 0.5]


def test_missed_weight_0_leaves_their_states_out_of_the_distillation(population,
                                                                       monkeypatch):
    """With missed_weight = 0 (and over two iterations) the distillation gets only the rows
    of trials whose weight is not 0, unweighted, and the search runs on."""
    import xcsf_policy_node.distill as distill_module
    from ceps_node import gradient_search
    seen, plain_d, plain_w = [], distill_module.distill, gradient_search.trial_weights

    def spy(model, states, trial, dirs, scale, **kw):
        seen.append((trial, kw.get('weight')))
        return plain_d(model, states, trial, dirs, scale, **kw)

    weights = []
    monkeypatch.setattr(distill_module, 'distill', spy)
    monkeypatch.setattr(gradient_search, 'trial_weights',
                        lambda *a: weights.append(plain_w(*a)) or weights[-1])
    cfg = CEPSConfig(**{**SMALL, 'M': 8, 'T': 2, 'H': 400}, step_rule='distill',
                     missed_weight=0.0)
    ev, theta0 = evaluator(population, cfg)
    opt = run_search(cfg, theta0, ev, model=ev.policy.model)
    assert len(seen) == len(weights) == 2 and opt.iteration == 2
    assert opt.last['trials_left_out'] == int(np.sum(weights[-1] == 0))
    for (trial, w), tw in zip(seen, weights):
        assert w is None and set(np.unique(trial)) == set(np.flatnonzero(tw > 0))


def test_a_miss_is_scored_by_its_closest_approach_when_w_close_is_set():
    """Two variants of a trial that misses: one stays 5 cm off all along, the other passes
    1.5 cm off once and is 20 cm off otherwise. The discounted distance prefers the first;
    with w_close the closest approach decides, for the second. A trial one of whose variants
    reached its target is scored by J alone."""
    from arm_sim_node.plant import inverse_kinematics
    from ceps_node.gradient_search import trial_scores
    target = np.array([-0.05, 0.45])
    q_star = inverse_kinematics(target)[0]

    def episode(offsets):
        q = inverse_kinematics(target + np.c_[np.asarray(offsets), np.zeros(len(offsets))])[0]
        return np.column_stack([np.tile(q_star, (len(q), 1)), q, np.zeros((len(q), 2))])

    steady, passing = np.full(50, 0.05), np.full(50, 0.2)
    passing[20] = 0.015
    S = np.concatenate([episode(steady), episode(passing)])
    soff = np.array([0, 50, 100])
    J = np.zeros((2, 1))
    missed = np.zeros((2, 1), bool)
    assert np.argmax(trial_scores(J, missed, S, soff, 1.0)[:, 0]) == 0
    s = trial_scores(J, missed, S, soff, 1.0, w_close=1000.0)[:, 0]
    assert np.argmax(s) == 1
    plain = trial_scores(J, missed, S, soff, 1.0)[:, 0]
    assert np.allclose(plain - s, 1000.0 * np.array([0.05, 0.015]))
    J2 = np.array([[1.0], [2.0]])
    assert np.array_equal(trial_scores(J2, np.array([[False], [True]]), S, soff, 1.0,
                                       w_close=1000.0), J2)
