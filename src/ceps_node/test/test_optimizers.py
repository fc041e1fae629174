"""CEPS and sep-CMA-ES on toy objectives, the seed trick, checkpoint/resume (no ROS)."""
from __future__ import annotations

import numpy as np
import pytest
from arm_sim_node.generation import Generation
from arm_sim_node.noise import gaussian_vector

from ceps_node.optimizers import CEPS, CEPSConfig, iteration_seeds, make_optimizer, paper
from ceps_node.search import (InProcessEvaluator, load_checkpoint, request_table,
                              run_search, sample_means, save_checkpoint, summary,
                              trial_targets)
from ceps_node.policies import LinearPolicy


def quadratic(target):
    def evaluate(gen: Generation, noise_seed: int) -> np.ndarray:
        X = gen.thetas(np.arange(gen.N))
        return -np.sum((X - target) ** 2, axis=1)
    return evaluate


def test_paper_preset_and_sigma_reading():
    cfg = paper()
    assert (cfg.T, cfg.N, cfg.M, cfg.rho, cfg.sigma0_sq, cfg.sigma_bar_sq, cfg.H) == \
        (40, 100, 121, 0.01, 0.01, 0.01, 1000)
    assert cfg.n_elite == 1 and cfg.episodes == 40 * 101 * 121  # 484,000 + the means
    opt = CEPS(cfg, np.zeros(5))
    gen = opt.ask()
    # 100 samples, then the mean itself (seed -1) for the best-so-far
    assert np.allclose(gen.sigma, 0.1) and gen.N == 101 and gen.M == 121
    assert gen.seeds[-1] == -1 and np.array_equal(gen.theta(100), np.zeros(5))
    J = np.arange(101.0)
    opt.tell(J)
    # one elite among the samples: the new mean is the best sample, sigma^2 = 0 + sigma_bar^2
    assert np.allclose(opt.mu, gen.theta(99)) and np.allclose(opt.sigma ** 2, 0.01)
    # the evaluated mean (J = 100) is the best policy so far, though not an elite
    assert opt.best_J == 100.0 and np.array_equal(opt.best_theta, np.zeros(5))
    assert opt.history_mean_J.tolist() == [100.0] and opt.history_J.shape == (1, 100)


def test_general_elite_spread_per_dimension():
    cfg = CEPSConfig(N=10, rho=0.3, T=2, M=1, sigma_bar_sq=0.04)
    opt = CEPS(cfg, np.zeros(4))
    gen = opt.ask()
    J = np.append(np.arange(10.0), 20.0)  # the mean's J takes no part in the elite
    opt.tell(J)
    elite = gen.thetas(np.array([9, 8, 7]))
    assert np.allclose(opt.mu, elite.mean(0))
    assert np.allclose(opt.sigma ** 2, elite.std(0) + 0.04)  # as printed: std + sigma_bar^2
    opt2 = CEPS(CEPSConfig(N=10, rho=0.3, T=2, M=1, sigma_bar_sq=0.04, elite_spread='var'),
                np.zeros(4))
    opt2.ask()
    opt2.tell(J)
    assert np.allclose(opt2.sigma ** 2, elite.var(0) + 0.04)


@pytest.mark.parametrize('name', ['ceps', 'sep_cma'])
def test_quadratic_converges(name):
    target = np.linspace(-1, 1, 8)
    cfg = CEPSConfig(optimizer=name, T=60, N=20, M=1, rho=0.25, sigma0_sq=0.25,
                     sigma_bar_sq=1e-4, seed=3, elite_spread='var')
    opt = run_search(cfg, np.zeros(8), quadratic(target))
    d0 = np.sum(target ** 2)
    assert -opt.best_J < 0.01 * d0
    assert np.sum((opt.best_theta - target) ** 2) == pytest.approx(-opt.best_J)


@pytest.mark.parametrize('name', ['ceps', 'sep_cma'])
def test_noisy_objective_best_never_decreases(name):
    cfg = CEPSConfig(optimizer=name, T=25, N=10, M=1, seed=1)
    seen = []

    def noisy(gen, noise_seed):
        X = gen.thetas(np.arange(gen.N))
        rng = np.random.default_rng(noise_seed)
        return -np.sum(X ** 2, 1) + rng.normal(0, 1.0, gen.N)

    opt = run_search(cfg, np.ones(6), noisy, on_progress=lambda p: seen.append(p['best_J']))
    assert len(seen) == 25 and np.all(np.diff(seen) >= 0)
    assert opt.best_J == max(opt.history_J.max(1))


@pytest.mark.parametrize('name', ['ceps', 'sep_cma'])
def test_seed_trick_worker_rebuilds_optimizer_samples(name):
    cfg = CEPSConfig(optimizer=name, T=3, N=6, M=2, seed=11)
    opt = make_optimizer(cfg, np.linspace(0, 1, 50))
    opt.tell(np.arange(7.0))
    gen = opt.ask()
    X = gen.thetas(np.arange(7))
    # what a worker does: the message only, then theta_i = mu + sigma * eps(seed_i)
    wire = Generation.from_fields(*gen.to_fields())
    for i in range(7):
        if i < 6:
            assert np.array_equal(wire.theta(i), wire.mu + wire.sigma * gaussian_vector(
                int(wire.seeds[i]), wire.D))
        assert np.array_equal(wire.theta(i), X[i])
    # the optimiser moves to the sample a worker rebuilt (CEPS: mu <- the elite)
    J = np.array([0, 0, 50.0, 0, 0, 0, -1])
    opt.tell(J)
    if name == 'ceps':
        assert np.array_equal(opt.mu, wire.theta(2))
    assert np.array_equal(opt.best_theta, wire.theta(2)) and opt.best_J == 50.0
    seeds, _ = iteration_seeds(11, 1, 6)
    assert np.array_equal(wire.seeds[:6], seeds) and wire.seeds.max() < 2 ** 53
    assert wire.seeds[6] == -1 and np.array_equal(wire.theta(6), wire.mu)


@pytest.mark.parametrize('name', ['ceps', 'sep_cma'])
def test_checkpoint_resume_equals_uninterrupted(tmp_path, name):
    cfg = CEPSConfig(optimizer=name, T=6, N=8, M=1, seed=5)
    ev = quadratic(np.full(10, 0.5))
    full = run_search(cfg, np.zeros(10), ev)
    ck = tmp_path / 'run.npz'
    part = run_search(cfg, np.zeros(10), ev, checkpoint=ck, max_iterations=2)
    assert part.iteration == 2 and ck.exists()
    again = run_search(cfg, np.zeros(10), ev, checkpoint=ck, max_iterations=1)
    assert again.iteration == 3
    res = run_search(cfg, np.zeros(10), ev, checkpoint=ck)
    assert res.iteration == 6
    assert np.array_equal(res.history_J, full.history_J)
    assert np.array_equal(res.best_theta, full.best_theta) and res.best_J == full.best_J
    assert list(tmp_path.iterdir()) == [ck]  # no temporary files left
    # iteration times survive the resumes: the search's wall time is their sum
    assert res.iteration_s.shape == (6,) and np.all(res.iteration_s > 0)
    s = summary(res)
    assert s['seconds'] == pytest.approx(res.iteration_s.sum()) and not s['seconds_estimated']
    with np.load(ck) as z:  # a checkpoint of an older version, without times
        old = {k: z[k] for k in z.files if k != 'iteration_s'}
    opt = make_optimizer(cfg, np.zeros(10))
    opt.load_state(old)
    opt.iteration_s = np.append(opt.iteration_s, 2.0)
    assert summary(opt)['seconds'] == 12.0 and summary(opt)['seconds_estimated']
    with pytest.raises(ValueError, match='different configuration'):
        load_checkpoint(ck, CEPSConfig(optimizer=name, T=7, N=8, M=1, seed=5), np.zeros(10))
    ck.write_bytes(ck.read_bytes()[:100])
    with pytest.raises(ValueError, match='cannot read checkpoint'):
        load_checkpoint(ck, cfg, np.zeros(10))


def _noisy_bowl(gen, noise_seed):
    """-|theta - 1|^2 plus evaluation noise that dwarfs the samples' differences."""
    X = gen.thetas(np.arange(gen.N))
    return -np.sum((X - 1.0) ** 2, 1) + np.random.default_rng(noise_seed).normal(0, 3, gen.N)


def _noisy_cfg(name, seed, final='best'):
    return CEPSConfig(optimizer=name, T=15, N=12, M=1, rho=0.5, sigma0_sq=0.04,
                      sigma_bar_sq=1e-4, seed=seed, elite_spread='var', final=final)


@pytest.mark.parametrize('name', ['ceps', 'sep_cma'])
def test_final_mean_is_read_from_the_same_checkpoint(tmp_path, name):
    cfg, ck = _noisy_cfg(name, 2), tmp_path / 'ck.npz'
    best = run_search(cfg, np.zeros(20), _noisy_bowl, checkpoint=ck)
    assert np.array_equal(best.result_theta, best.best_theta)
    mean_cfg = _noisy_cfg(name, 2, final='mean')
    assert mean_cfg.same_search(cfg) and not mean_cfg.same_search(_noisy_cfg(name, 3))
    # the finished search read back with final='mean': no sample changes, no iteration runs
    mean = run_search(mean_cfg, np.zeros(20), _noisy_bowl, checkpoint=ck)
    assert mean.iteration == 15 and np.array_equal(mean.history_J, best.history_J)
    mu = mean._mean_sigma()[0]
    assert np.array_equal(mean.result_theta, mu) and not np.array_equal(mu, best.best_theta)
    assert summary(mean)['final'] == 'mean' and summary(best)['final'] == 'best'


def test_sep_cma_one_point_ask_changes_nothing():
    # SepCMA asks cma for one point (its draws are discarded): the state it reaches is the
    # one that a full-population ask before each tell reaches, bit for bit
    import cma
    cfg = _noisy_cfg('sep_cma', 4)
    opt = make_optimizer(cfg, np.zeros(20))
    ref = make_optimizer(cfg, np.zeros(20)).es
    for _ in range(6):
        gen = opt.ask()
        J = _noisy_bowl(gen, opt.noise_seed)
        ref.ask()
        ref.tell(gen.thetas(np.arange(cfg.N)), -J[:cfg.N], check_points=False)
        opt.tell(J)
    assert isinstance(ref, cma.CMAEvolutionStrategy) and ref.countiter == opt.es.countiter == 6
    assert np.array_equal(ref.mean, opt.es.mean) and ref.sigma == opt.es.sigma
    assert np.array_equal(ref.stds, opt.es.stds)


def test_final_mean_averages_the_evaluation_noise_out():
    # sep-CMA-ES recombines ~N/2 parents: its mean lies nearer the optimum than the sample
    # with the luckiest single evaluation, summed over seeds
    err = {'best': 0.0, 'mean': 0.0}
    for seed in range(5):
        opt = run_search(_noisy_cfg('sep_cma', seed), np.zeros(20), _noisy_bowl)
        err['best'] += np.sum((opt.best_theta - 1.0) ** 2)
        err['mean'] += np.sum((opt._mean_sigma()[0] - 1.0) ** 2)
    assert err['mean'] < 0.95 * err['best'] < 0.95 * 5 * 20


def test_bad_settings_are_rejected():
    for kw, msg in [({'optimizer': 'adam'}, 'unknown optimizer'), ({'N': 1}, 'N must'),
                    ({'M': 0}, 'M must'), ({'rho': 0.0}, 'rho'), ({'sigma0_sq': -1}, 'sigma0_sq'),
                    ({'elite_spread': 'x'}, 'elite_spread'), ({'final': 'last'}, 'final')]:
        with pytest.raises(ValueError, match=msg):
            CEPSConfig(**kw)
    opt = CEPS(CEPSConfig(N=4, T=1, M=1), np.zeros(3))
    with pytest.raises(ValueError):
        opt.tell(np.zeros(4))  # 4 samples + the mean
    opt.tell(np.zeros(5))
    with pytest.raises(RuntimeError):
        opt.ask()


def test_in_process_evaluator_split_invariance():
    q = trial_targets(3, np.array([[1.0, 1.2], [0.6, 1.8], [1.4, 0.9]]))
    cfg = CEPSConfig(N=4, M=3, T=1, H=150, seed=2)
    rng = np.random.default_rng(0)
    opt = CEPS(cfg, rng.normal(0, 0.3, LinearPolicy.dim))
    gen = opt.ask()
    whole = InProcessEvaluator(LinearPolicy(), q, horizon=150)
    split = InProcessEvaluator(LinearPolicy(), q, horizon=150, max_batch=5)
    J = whole(gen, opt.noise_seed)
    assert J.shape == (5,) and np.array_equal(J, split(gen, opt.noise_seed))
    # a shuffled request table played in two halves gives the same per-episode results
    rows = request_table(gen, q, opt.noise_seed)[rng.permutation(15)]
    res = np.concatenate([whole.play(rows[:7], gen), whole.play(rows[7:], gen)])
    assert np.array_equal(sample_means(res[:, 0], res[:, 1], 5, 3), J)
    with pytest.raises(ValueError):
        sample_means(res[1:, 0], res[1:, 1], 5, 3)


def test_common_noise_samples_meet_the_same_noise_per_trial():
    q = trial_targets(3, np.array([[1.0, 1.2], [0.6, 1.8], [1.4, 0.9]]))
    theta = np.random.default_rng(1).normal(0, 0.3, LinearPolicy.dim)
    gen = Generation(0, 3, [-1, -1, 5], theta, [0.1])  # the mean twice, then a sample
    rows = request_table(gen, q, 9, common_noise=True)
    assert rows.shape == (9, 5) and rows[:, 4].tolist() == [0, 1, 2] * 3
    assert request_table(gen, q, 9)[:, 4].tolist() == list(range(9))
    crn = InProcessEvaluator(LinearPolicy(), q, horizon=150, noise_std=0.2, common_noise=True)
    own = InProcessEvaluator(LinearPolicy(), q, horizon=150, noise_std=0.2)
    Jc, Jo = crn(gen, 9), own(gen, 9)
    assert Jc[0] == Jc[1] != Jc[2]   # the same policy, the same noise: the same J
    assert Jo[0] != Jo[1]            # its own noise per episode
    # split invariance holds with common noise too
    split = InProcessEvaluator(LinearPolicy(), q, horizon=150, noise_std=0.2, max_batch=4,
                               common_noise=True)
    assert np.array_equal(split(gen, 9), Jc)


@pytest.mark.parametrize('name', ['ceps', 'sep_cma'])
def test_patience_stops_where_the_full_run_held_the_same_policy(tmp_path, name):
    def noisy(gen, noise_seed):   # improvements get rare: the best stalls before T
        X = gen.thetas(np.arange(gen.N))
        return -np.sum(X ** 2, 1) + np.random.default_rng(noise_seed).normal(0, 3.0, gen.N)

    cfg = CEPSConfig(optimizer=name, T=40, N=6, M=1, seed=2, patience=3)
    opt = run_search(cfg, np.ones(6), noisy)
    assert opt.stalled and opt.iteration == opt.best_iteration + 1 + 3 < 40
    assert summary(opt)['stalled'] and summary(opt)['iterations'] == opt.iteration
    full = run_search(CEPSConfig(optimizer=name, T=40, N=6, M=1, seed=2), np.ones(6), noisy)
    # patience changes no sample: the full run's first iterations, and its policy there
    assert np.array_equal(full.history_J[:opt.iteration], opt.history_J)
    short = run_search(CEPSConfig(optimizer=name, T=opt.iteration, N=6, M=1, seed=2),
                       np.ones(6), noisy)
    assert np.array_equal(short.best_theta, opt.best_theta) and not short.stalled
    # a checkpoint of the full run resumes under another patience (the same search)
    ck = tmp_path / 'run.npz'
    run_search(CEPSConfig(optimizer=name, T=40, N=6, M=1, seed=2), np.ones(6), noisy,
               checkpoint=ck, max_iterations=2)
    again = run_search(cfg, np.ones(6), noisy, checkpoint=ck)
    assert again.iteration == opt.iteration and np.array_equal(again.best_theta, opt.best_theta)
    with pytest.raises(ValueError, match='patience'):
        CEPSConfig(patience=-1)
