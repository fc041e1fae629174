"""bench xcsf: our XCSF beside Preen's `xcsf` (PyPI 1.5.0) on the same data and budget.

Both: 100,000 iterations, N = 6,400, tournament selection 0.4, RLS linear predictions,
one thread for Preen (omp_num_threads=1). Preen's hyperellipsoids are axis-aligned, ours
rotate. Functions: crossed ridge on [-1, 1]^2, sine-in-sine on [0, 1]^2 (mapped to
[-1, 1]^2 for both), and the QOPS demonstrations (from XCSF_DEMOS_DIR, else recorded
once into bench/work). Also: 10,000-state batched prediction, single-state p99 latency, and
the time of one CEPS batch step (12,100 states x 100 theta variants).
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ITER, N = 100_000, 6400
PREEN = 'xcsf==1.5.0'
WORK = Path(__file__).resolve().parent / 'work'
DEMOS = [Path(os.environ['XCSF_DEMOS_DIR'])] if os.environ.get('XCSF_DEMOS_DIR') else []
"""Folders holding demos_learning.npz and demos_test.npz (XCSF_DEMOS_DIR); without
them the bench records its own into bench/work/ (QOPS in process, seed 0, noise 0.02)."""

TARGETS = {
    'xcsf_train_s': 'no slower than xcsf_train_s_preen (100k iterations, N = 6400)',
    'xcsf_predict_10k_s': '>= 10x faster than xcsf_predict_10k_s_preen',
    'xcsf_rmse': '<= 1.1 x xcsf_rmse_preen on each function',
    'xcsf_predict_p99_ms': '< 0.2 ms (single state)',
    'xcsf_ceps_policy_us_per_state': 'CEPS episodes (100 variants x 121 targets): matching '
                                     'sliced per target vs all classifiers (before)',
    'xcsf_policy_paper': 'reduced set >= 99% of QOPS; full set far above 12% of QOPS',
}


def crossed_ridge(rng, n):
    X = rng.uniform(-1, 1, (n, 2))
    u, v = X[:, 0], X[:, 1]
    y = np.maximum(np.maximum(np.exp(-10 * u ** 2), np.exp(-50 * v ** 2)),
                   1.25 * np.exp(-5 * (u ** 2 + v ** 2)))
    return X, y[:, None]


def sine_in_sine(rng, n):
    P = rng.uniform(0, 1, (n, 2))
    y = np.sin(4 * np.pi * (P[:, 0] + np.sin(np.pi * P[:, 1])))
    return 2 * P - 1, y[:, None]


def demo_files() -> tuple[Path, Path]:
    """(learning, test) demonstration files: from XCSF_DEMOS_DIR, else recorded once into
    bench/work/ by the planner in process (the 100 learning and 121 test targets)."""
    for d in DEMOS + [WORK]:
        lf, tf = d / 'demos_learning.npz', d / 'demos_test.npz'
        if lf.is_file() and tf.is_file():
            return lf, tf
    from arm_sim_node.task import learning_targets, test_targets
    from qops_node.dataset import generate_demonstrations, save
    WORK.mkdir(parents=True, exist_ok=True)
    for name, targets in (('learning', learning_targets(0)), ('test', test_targets())):
        print(f'   recording QOPS demonstrations of the {name} targets ...', flush=True)
        save(WORK / f'demos_{name}.npz', generate_demonstrations(targets, seed=0))
    return WORK / 'demos_learning.npz', WORK / 'demos_test.npz'


def demonstrations():
    """(X_train, Y_train, X_test, Y_test) normalised states -> activations."""
    from xcsf_policy_node.policy import normalise_states
    files = demo_files()
    from qops_node.dataset import load
    L, T = load(files[0]), load(files[1])
    return (normalise_states(L.states), L.actions, normalise_states(T.states), T.actions)


def ensure_preen():
    try:
        import xcsf  # noqa: F401
    except ImportError:
        req = Path(__file__).with_name('requirements.txt')
        subprocess.run([sys.executable, '-m', 'pip', 'install', '--quiet', '-r', str(req)],
                       check=True)


def preen_model(x_dim, y_dim, seed):
    import xcsf
    return xcsf.XCS(
        x_dim=x_dim, y_dim=y_dim, n_actions=1, omp_num_threads=1, random_state=seed,
        pop_size=N, max_trials=ITER, perf_trials=ITER, loss_func='mae', e0=0.01, alpha=1.0,
        nu=5.0, beta=0.1, delta=0.1, theta_del=20, init_fitness=0.01, init_error=0.0,
        set_subsumption=False, theta_sub=20, compaction=False, pop_init=False,
        ea={'select_type': 'tournament', 'select_size': 0.4, 'theta_ea': 50, 'lambda': 2,
            'p_crossover': 1.0, 'err_reduc': 1.0, 'fit_reduc': 0.1, 'subsumption': True,
            'pred_reset': False},
        condition={'type': 'hyperellipsoid',
                   'args': {'min': -1.0, 'max': 1.0, 'spread_min': 0.02, 'eta': 0.0}},
        prediction={'type': 'rls_linear',
                    'args': {'x0': 1.0, 'lambda': 1.0, 'scale_factor': 1000.0}})


def rmse(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)))


def run_pair(Xtr, Ytr, Xte, Yte, seed=1):
    """Both systems on the same data and budget. Our classifier error is JavaXCSF's sum of
    absolute output errors, Preen's the mean (loss 'mae'): epsilon0 = m x 0.01 makes the
    two accuracy criteria the same (identical for one output)."""
    from xcsf_policy_node.config import XCSFConfig
    from xcsf_policy_node.xcsf import XCSF
    m = Ytr.shape[1]
    ours = XCSF(Xtr.shape[1], m, XCSFConfig(max_size=N, iterations=ITER, epsilon0=0.01 * m))
    t0 = time.perf_counter()
    ours.fit(Xtr, Ytr, rng=seed)
    t_ours = time.perf_counter() - t0
    pre = preen_model(Xtr.shape[1], Ytr.shape[1], seed)
    t0 = time.perf_counter()
    pre.fit(Xtr, Ytr, shuffle=True, verbose=False)
    t_pre = time.perf_counter() - t0
    return ours, pre, {'train': t_ours, 'train_preen': t_pre,
                       'rmse': rmse(ours.predict(Xte)[0], Yte),
                       'rmse_preen': rmse(pre.predict(Xte), Yte)}


def run() -> dict:
    ensure_preen()
    from xcsf_policy_node.xcsf import XCSF
    warm = XCSF(2, 1)
    rng = np.random.default_rng(0)
    warm.fit(*crossed_ridge(rng, 100), iterations=10, rng=0)   # numba compile, not timed
    warm.predict(rng.uniform(-1, 1, (100, 2)))
    res = {'xcsf_rmse': {}, 'xcsf_rmse_preen': {}, 'xcsf_train_s_per_function': {},
           'xcsf_train_s_preen_per_function': {}}
    models = {}
    for name, fn in (('crossed_ridge', crossed_ridge), ('sine_in_sine', sine_in_sine)):
        rng = np.random.default_rng(7)
        Xtr, Ytr = fn(rng, 20_000)
        Xte, Yte = fn(rng, 10_000)
        ours, pre, r = run_pair(Xtr, Ytr, Xte, Yte)
        models[name] = (ours, pre, Xte)
        res['xcsf_rmse'][name], res['xcsf_rmse_preen'][name] = r['rmse'], r['rmse_preen']
        res['xcsf_train_s_per_function'][name] = r['train']
        res['xcsf_train_s_preen_per_function'][name] = r['train_preen']
    _, _, r = run_pair(*demonstrations())
    res['xcsf_rmse']['demonstrations'] = r['rmse']
    res['xcsf_rmse_preen']['demonstrations'] = r['rmse_preen']
    res['xcsf_train_s_per_function']['demonstrations'] = r['train']
    res['xcsf_train_s_preen_per_function']['demonstrations'] = r['train_preen']
    res['xcsf_train_s'] = res['xcsf_train_s_per_function']['crossed_ridge']
    res['xcsf_train_s_preen'] = res['xcsf_train_s_preen_per_function']['crossed_ridge']
    # batched prediction of 10,000 states (crossed-ridge populations)
    ours, pre, Xte = models['crossed_ridge']
    ours.predict(Xte)
    t0 = time.perf_counter()
    ours.predict(Xte)
    res['xcsf_predict_10k_s'] = time.perf_counter() - t0
    t0 = time.perf_counter()
    pre.predict(Xte)
    res['xcsf_predict_10k_s_preen'] = time.perf_counter() - t0
    res.update(policy_figures())
    return res


SUPPORT_RADIUS = 0.2
"""Support radius [normalised input units] of the gated policy figures."""


def policy_table(model, demos_test) -> dict:
    """The XCSF policy on the 121 test targets (noise seed 0) beside QOPS's demonstrations
    of the same targets: mean, sd, reached on the full and reduced sets, %QOPS."""
    from arm_sim_node.episodes import run_episodes
    from arm_sim_node.task import reduced_indices, test_targets
    from xcsf_policy_node.policy import XCSFPolicy
    tg = test_targets()
    red = reduced_indices(tg)
    t0 = time.perf_counter()
    r = run_episodes(XCSFPolicy(model), tg.q, seed=0)
    out = {'full': r.summary(), 'reduced': r.summary(red),
           'episodes_s': time.perf_counter() - t0}
    if demos_test is not None and np.allclose(demos_test.target_q, tg.q):
        J = demos_test.J
        out['qops_full'], out['qops_reduced'] = float(J.mean()), float(J[red].mean())
        out['pct_qops_full'] = out['full']['mean'] / out['qops_full']
        out['pct_qops_reduced'] = out['reduced']['mean'] / out['qops_reduced']
    return out


def ceps_policy_cost(model, K: int = 100, H: int = 60, support=None) -> dict:
    """Policy time per state while playing CEPS episodes (K theta variants x the 121 test
    targets: one batch of K x 121 states per step, H steps): matching sliced per target
    against the quadratic-form test over all classifiers (the path before) as the baseline;
    both play the same episodes (same predictions up to rounding). With a support
    (support.Support), also the sliced path acting only inside it."""
    from arm_sim_node.episodes import run_episodes
    from arm_sim_node.task import test_targets
    from xcsf_policy_node.policy import XCSFPolicy, normalise_states
    rng = np.random.default_rng(3)
    q = np.tile(test_targets().q, (K, 1))
    thetas = model.get_theta() + 0.01 * rng.standard_normal((K, model.n_theta))
    variant_of = lambda e: np.asarray(e) // 121
    timed = {}

    def clock(name, policy):
        spent = [0.0, 0]

        def timed_policy(S, e):
            t0 = time.perf_counter()
            u = policy(S, e)
            spent[0] += time.perf_counter() - t0
            spent[1] += len(S)
            return u
        r = run_episodes(timed_policy, q, seed=1, horizon=H)
        timed[name] = {'us_per_state': spent[0] / spent[1] * 1e6, 'states': spent[1],
                       'mean_J': float(r.J.mean())}

    run_episodes(XCSFPolicy(model, thetas, variant_of), q[:2], seed=1, horizon=5)   # compile
    clock('sliced_per_target', XCSFPolicy(model, thetas, variant_of))
    clock('all_classifiers', lambda S, e: np.clip(model.predict_variants(
        normalise_states(S), variant_of(e), thetas), 0.0, 1.0))
    if support is not None:
        model.support = support
        try:
            clock('sliced_inside_support', XCSFPolicy(model, thetas, variant_of))
        finally:
            model.support = None
    base = timed['all_classifiers']['us_per_state']
    for v in timed.values():
        v['speed-up'] = base / v['us_per_state']
    return {'K': K, 'H': H, **timed}


def policy_figures() -> dict:
    """Single-state latency and the policy cost in CEPS episodes (ceps_policy_cost), on the
    population (N = 6400) trained
    with the paper preset on the learning demonstrations (else a synthetic 6-D map); with
    demonstrations also the policy's scores on the test targets (paper preset and a tuned
    epsilon0, and the paper preset acting within its demonstrations' support of radius
    SUPPORT_RADIUS)."""
    from xcsf_policy_node.config import paper
    from xcsf_policy_node.support import Support
    from xcsf_policy_node.policy import XCSFPolicy, normalise_states
    from xcsf_policy_node.xcsf import XCSF
    from arm_sim_node.task import test_targets
    rng = np.random.default_rng(3)
    res = {}
    files = demo_files()
    if files is not None:
        from qops_node.dataset import load
        L, T = load(files[0]), load(files[1])
        X, Y = normalise_states(L.states), L.actions
    else:
        X = rng.uniform(-1, 1, (20_000, 6))
        Y = 0.5 + 0.4 * np.sin(X @ rng.normal(size=(6, 6)))
    t0 = time.perf_counter()
    model = XCSF(6, 6, paper()).fit(X, Y, rng=0)
    res['xcsf_policy_train_s'] = time.perf_counter() - t0
    if files is not None:
        res['xcsf_policy_paper'] = policy_table(model, T)
        tuned = XCSF(6, 6, paper().replace(epsilon0=0.003)).fit(X, Y, rng=0)
        res['xcsf_policy_eps0_0.003'] = policy_table(tuned, T)
    support = Support(X, SUPPORT_RADIUS)
    if files is not None:
        model.support = support
        res[f'xcsf_policy_paper_support_{SUPPORT_RADIUS}'] = policy_table(model, T)
        model.support = None
    # one episode's first state (target and start posture of a demonstration)
    s = np.concatenate([L.target_q[0] if files is not None else [1.0, 1.0], [0.5, 0.59, 0, 0]])[None]
    lat = {}
    for name, sup in (('', None), ('_support', support)):
        model.support = sup
        pol = XCSFPolicy(model)
        for _ in range(300):        # warm: the serial kernels' first calls load their cache
            pol.actions(s)
        t = []
        for _ in range(3000):
            t0 = time.perf_counter()
            pol.actions(s)
            t.append(time.perf_counter() - t0)
        lat[name] = t
    model.support = None
    res['xcsf_ceps_policy_us_per_state'] = ceps_policy_cost(model, support=support)
    res.update({'xcsf_predict_p50_ms': float(np.percentile(lat[''], 50) * 1e3),
                'xcsf_predict_p99_ms': float(np.percentile(lat[''], 99) * 1e3),
                'xcsf_predict_p99_ms_support': float(np.percentile(lat['_support'], 99) * 1e3),
                'xcsf_policy_population': model.pop.size,
                'xcsf_policy_data': 'demonstrations' if files is not None else 'synthetic 6-D'})
    return res
