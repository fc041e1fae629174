"""CEPS through the processes: paper-protocol time, plant steps/s, time split, scaling.

Every figure runs the real processes (one ceps node, k workers = arm_sim + xcsf_policy
pairs in /w0.. /w{k-1}) on an XCSF population: $CEPS_BENCH_POPULATION if set, else one
trained here (paper preset: 100,000 iterations, N = 6,400, on QOPS demonstrations of the
100 learning targets planned in-process; 'population' in the results says which). The
baseline of the time split is the same episodes played in this process (ArmBatch + the
same XCSF policy), timed per part: simulation, policy prediction; messaging = the rest.

Sizes (environment, to fit the machine): CEPS_BENCH_PROBE_N samples of a paper iteration
(M = 121, H = 1000; default 100: one whole paper iteration, 12,100 states per step) are
played through the processes, and the paper protocol time is extrapolated from them
(x 101/(N+1) x 40; a small N overstates it, the per-step messaging then being shared by
fewer states) unless CEPS_BENCH_FULL=1 runs it whole.
Scaling and linearity use H = CEPS_BENCH_H (default 300) to stay short.
'gradient' times an iteration of the gradient optimiser (M = 121, H = CEPS_BENCH_H: mu and 4
line steps played and differentiated by the worker) through one worker pair, beside the
same iteration in this process (play and backward pass timed apart), and an iteration of its
distill rule (mu + 3 scales of the distilled step, recorded; mu differentiated from the
records; each trial's line of 4 steps: 8 M episodes, M differentiated; the least-squares
solve in the ceps node) the same two ways, and through the processes beside the same
iteration with the winner played again (record_winner false, 9 M episodes; ABBA).
CEPS_BENCH_PARTS picks the parts (default probe,scaling,linearity,compare,sigma,hosts,
gradient); the
sigma sweep plays CEPS_BENCH_SIGMA_N (default 10) samples per sigma on the population.
'hosts' runs searches of HOSTS_T iterations (N = CEPS_BENCH_HOSTS_N, default 32, M = 121,
H = CEPS_BENCH_H; the iterations after the first HOSTS_SETTLE timed) on one worker pair in
one network-namespace host and on two pairs in two hosts, in the order 1, 2, 2, 1 (each
host pinned to its own core, the ceps node in a third; each host its own /dev/shm, so a
host's sim and policy share memory and the hosts talk UDPv4; CEPS_BENCH_HOSTS_SHM=0: UDPv4
only; tests/netns.py); it needs root and `ip netns`, and says why where they are missing. Its baseline (`core_ceiling`) plays the first generation's
episodes in process on one core, then split as the 2-host search split its last
iteration, a part on each of the two cores at once.
"""
from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

TARGETS = {
    'ceps_paper_protocol_s': '<= 1200 s (T=40, N=100, M=121, H=1000 through the processes)',
    'ceps_plant_steps_per_s': 'paper protocol needs >= 4e5 steps/s to fit 1200 s',
    'ceps_scaling_throughput_ratio': '1, 2, 4 worker pairs: throughput ratio to 1 pair',
    'ceps_iteration_linearity': 'per-iteration time ~ N M (ratio ~2 when N or M doubles)',
    'ceps_vs_sep_cma': 'CEPS and sep-CMA-ES at equal episode budget (in-process)',
    'ceps_sigma_sweep': 'J of one generation of samples at several sigma, beside the J of mu',
    'ceps_gradient_iteration_s': 'one gradient-optimiser iteration through the processes, '
                                 'beside the same in-process (baseline)',
    'ceps_distill_iteration_s': 'one iteration of the distill rule through the processes, '
                                'beside the same in-process (baseline)',
    'ceps_two_hosts_throughput_ratio': '>= 1.8: episodes/s with worker pairs on 2 network-'
                                       'namespace hosts (a core each, UDPv4 between them) over 1 host',
}
ROOT = Path(__file__).resolve().parent.parent


def _population(work: Path) -> tuple[str, str]:
    given = os.environ.get('CEPS_BENCH_POPULATION')
    if given:
        return given, f'given: {given}'
    from arm_sim_node.task import learning_targets
    from qops_node.dataset import generate_demonstrations
    from xcsf_policy_node import population_file
    from xcsf_policy_node.config import paper
    from xcsf_policy_node.policy import normalise_states
    from xcsf_policy_node.xcsf import XCSF
    t0 = time.perf_counter()
    ds = generate_demonstrations(learning_targets(), seed=0)
    t1 = time.perf_counter()
    model = XCSF(6, 6, paper()).fit(normalise_states(ds.states), ds.actions, rng=0)
    path = population_file.save(model, work / 'population.npz')
    t2 = time.perf_counter()
    return str(path), (f'trained in the bench: QOPS demonstrations of the 100 learning '
                       f'targets ({t1 - t0:.0f} s), XCSF paper preset ({t2 - t1:.0f} s), '
                       f'{model.pop.size} classifiers, D = {model.n_theta}')


class Cluster:
    """k worker pairs + one ceps node as processes, driven through their services; env
    (executable name -> variables) is added to those nodes' environment."""

    def __init__(self, population: str, work: Path, env: dict[str, dict] | None = None):
        from ceps_node.driver import SystemDriver
        self.population, self.work, self.env = population, work, env or {}
        self.procs: dict[str, list] = {}
        self.ceps = None
        self.driver = SystemDriver('ceps_bench')
        self.n_logs = 0

    def _start(self, pkg, exe, *args):
        from tests.support import NodeProcess
        self.n_logs += 1
        return NodeProcess(pkg, exe, *args, log=self.work / f'{exe}-{self.n_logs}.log',
                           env=self.env.get(exe))

    def workers(self, k: int) -> list[str]:
        for ns in [f'/w{i}' for i in range(k)]:
            if ns not in self.procs:
                self.procs[ns] = [
                    self._start('arm_sim_node', 'arm_sim', '--ros-args', '-r', f'__ns:={ns}',
                                '-p', 'mode:=lockstep'),
                    self._start('xcsf_policy_node', 'xcsf_policy', '--ros-args', '-r',
                                f'__ns:={ns}', '-p', 'use_generation:=true',
                                '-p', f'population_file:={self.population}')]
        for ns in [n for n in self.procs if int(n[2:]) >= k]:
            for p in self.procs.pop(ns):
                p.stop()
        names = [f'/w{i}' for i in range(k)]
        for ns in names:  # every pair up (population loaded) before the run starts
            self.driver.trigger(f'{ns}/xcsf_policy/info', timeout=120)
            self.driver.trigger(f'{ns}/arm_sim/stats', timeout=120)
        return names

    def run(self, k: int, **params) -> dict:
        """One CEPS run on k workers; returns the summary (with 'seconds'). Workers new to
        this cluster first play a tiny warm-up run (JIT compilation out of the figures)."""
        fresh = any(f'/w{i}' not in self.procs for i in range(k))
        names = self.workers(k)
        if fresh and not params.get('_warm'):
            self.run(k, T=1, N=2, M=2 * k, H=20, eval_mean=False, _warm=True)
        params.pop('_warm', None)
        if self.ceps is None:
            self.ceps = self._start('ceps_node', 'ceps', '--ros-args', '-p',
                                    f'population_file:={self.population}')
        out = self.work / f"run{self.n_logs}"
        from ceps_node.search_client import run_search
        return run_search(self.driver, {**params, 'output_dir': str(out), 'resume': False},
                          names)

    def close(self):
        for ps in self.procs.values():
            for p in ps:
                p.stop()
        if self.ceps is not None:
            self.ceps.stop()
        self.driver.close()


def paper_sigma_sq() -> float:
    """sigma0^2 (= sigma_bar^2) of ros_ws/config/paper.yaml: the paper protocol's samples."""
    from ceps_node.experiment_config import load_config
    return float(load_config(ROOT / 'ros_ws' / 'config' / 'paper.yaml').node('ceps')['sigma0_sq'])


def first_generation(population: str, **cfg):
    """(evaluator, generation, optimiser): CEPS's first generation on a population file
    (CEPSConfig(T=1, **cfg)) and an InProcessEvaluator of its M trials of the test targets,
    warmed up (one episode played: the kernels loaded)."""
    from ceps_node.optimizers import CEPS, CEPSConfig
    from ceps_node.policies import XCSFVariantPolicy, load_population
    from ceps_node.search import InProcessEvaluator, request_table, target_set, trial_targets
    model, theta0 = load_population(population)
    opt = CEPS(CEPSConfig(T=1, **cfg), theta0)
    ev = InProcessEvaluator(XCSFVariantPolicy(model),
                            trial_targets(opt.cfg.M, target_set('test')), horizon=opt.cfg.H)
    gen = opt.ask()
    ev.play(request_table(gen, ev.q_trials, opt.noise_seed)[:1], gen)
    return ev, gen, opt


def _in_process(population: str, N: int, M: int, H: int, seed: int = 0,
                sigma_sq: float = 0.01) -> dict:
    ev, gen, opt = first_generation(population, N=N, M=M, H=H, seed=seed,
                                    sigma0_sq=sigma_sq, sigma_bar_sq=sigma_sq)
    ev.timings = {'simulation': 0.0, 'policy': 0.0, 'steps': 0}
    t0 = time.perf_counter()
    J = ev(gen, opt.noise_seed)
    return {**ev.timings, 'wall': time.perf_counter() - t0, 'mean_J': float(J.mean())}


def evaluate_theta(policy, theta, M: int, H: int, noise_seed: int) -> float:
    """Mean J of one parameter vector over the M trials on the given episode noise."""
    from arm_sim_node.generation import Generation
    from ceps_node.search import InProcessEvaluator, target_set, trial_targets
    ev = InProcessEvaluator(policy, trial_targets(M, target_set('test')), horizon=H)
    return float(ev(Generation(0, M, [-1], theta, [0.0]), noise_seed)[0])


def compare_optimizers(work: Path, T: int, N: int, M: int = 121, H: int = 1000,
                       sigma_sq: float = 0.01) -> dict:
    """CEPS vs sep-CMA-ES at equal episode budget (T N M), in-process, on a small XCSF
    population (<= 300 classifiers, 30,000 iterations on the QOPS demonstrations), and
    both final policies re-evaluated on fresh episode noise beside the start policy."""
    from arm_sim_node.task import learning_targets
    from ceps_node.optimizers import CEPSConfig
    from ceps_node.policies import XCSFVariantPolicy
    from ceps_node.search import (InProcessEvaluator, run_search, summary, target_set,
                                  trial_targets)
    from qops_node.dataset import generate_demonstrations
    from xcsf_policy_node.config import paper
    from xcsf_policy_node.policy import normalise_states
    from xcsf_policy_node.xcsf import XCSF
    ds = generate_demonstrations(learning_targets(), seed=0)
    model = XCSF(6, 6, paper().replace(max_size=300)).fit(
        normalise_states(ds.states), ds.actions, iterations=30_000, rng=0)
    policy = XCSFVariantPolicy(model)
    theta0 = model.get_theta()
    fresh = 2 ** 40 + 7  # a noise seed no iteration draws
    out = {'budget_episodes': T * (N + 1) * M, 'T': T, 'N': N, 'M': M, 'H': H,
           'sigma0_sq = sigma_bar_sq': sigma_sq, 'D': int(theta0.size),
           'start_J_fresh_noise': evaluate_theta(policy, theta0, M, H, fresh)}
    for name in ('ceps', 'sep_cma'):
        cfg = CEPSConfig(optimizer=name, T=T, N=N, M=M, H=H, seed=0, sigma0_sq=sigma_sq,
                         sigma_bar_sq=sigma_sq)
        ev = InProcessEvaluator(policy, trial_targets(M, target_set('test')), horizon=H)
        t0 = time.perf_counter()
        opt = run_search(cfg, theta0, ev)
        sm = summary(opt)
        out[name] = {'best_J': opt.best_J, 'seconds': time.perf_counter() - t0,
                     'best_J_curve': sm['curve']['best_J'], 'mean_J_curve': sm['curve']['mean_J'],
                     'mu_J_curve': sm['curve']['mu_J'],
                     'best_J_fresh_noise': evaluate_theta(policy, opt.best_theta, M, H, fresh)}
    return out


def sigma_sweep(population: str, sigmas_sq: list[float], N: int, M: int = 121,
                H: int = 1000, noise_seed: int = 3) -> dict:
    """How far a generation of samples theta_i = mu + sigma eps_i falls from mu = the
    population's weights, per sigma^2: mean and max sample J and the share that beats mu,
    all on common episode noise (in-process, M trials each, the same N seeds per sigma)."""
    from arm_sim_node.generation import Generation
    from ceps_node.policies import XCSFVariantPolicy, load_population
    from ceps_node.search import InProcessEvaluator, target_set, trial_targets
    model, theta0 = load_population(population)
    ev = InProcessEvaluator(XCSFVariantPolicy(model), trial_targets(M, target_set('test')),
                            horizon=H, common_noise=True)
    # common noise: trial j meets the same noise in every variant of every generation here
    mu_J = float(ev(Generation(0, M, [-1], theta0, [0.0]), noise_seed)[0])
    out = {'N': N, 'M': M, 'H': H, 'D': int(theta0.size), 'mu_J': mu_J, 'sweep': {}}
    for sq in sigmas_sq:
        J = ev(Generation(0, M, np.arange(1, N + 1), theta0, [np.sqrt(sq)]), noise_seed)
        out['sweep'][f'{sq:g}'] = {'mean_J': float(J.mean()), 'max_J': float(J.max()),
                                   'beats_mu': float(np.mean(J > mu_J))}
    return out


def run() -> dict:
    os.environ.setdefault('ROS_DOMAIN_ID', str(150 + os.getpid() % 50))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    work = Path(tempfile.mkdtemp(prefix='ceps_bench_', dir=ROOT / 'bench' / 'work'
                                 if (ROOT / 'bench' / 'work').is_dir() else None))
    population, pop_note = _population(work)
    probe_n = int(os.environ.get('CEPS_BENCH_PROBE_N', '100'))
    h_short = int(os.environ.get('CEPS_BENCH_H', '300'))
    full = os.environ.get('CEPS_BENCH_FULL') == '1'
    parts = os.environ.get('CEPS_BENCH_PARTS',
                           'probe,scaling,linearity,compare,sigma,hosts,gradient').split(',')
    res: dict = {'ceps_bench_population': pop_note}
    cl = Cluster(population, work)
    try:
        if 'probe' in parts:
            _probe(cl, res, population, probe_n, full)
        if 'scaling' in parts:
            _scaling(cl, res, h_short)
        if 'linearity' in parts:
            _linearity(cl, res, h_short)
        if 'gradient' in parts:
            _gradient(cl, res, population, h_short)
    finally:
        cl.close()
    if 'compare' in parts:
        ct, cn = int(os.environ.get('CEPS_BENCH_COMPARE_T', '10')), \
            int(os.environ.get('CEPS_BENCH_COMPARE_N', '10'))
        sq = float(os.environ.get('CEPS_BENCH_COMPARE_SIGMA_SQ', '0.01'))
        key = 'ceps_vs_sep_cma' if sq == 0.01 else f'ceps_vs_sep_cma_sigma_sq_{sq:g}'
        res[key] = compare_optimizers(work, ct, cn, sigma_sq=sq)
    if 'hosts' in parts:
        res['ceps_two_hosts_throughput_ratio'] = two_hosts(
            population, work, h_short, int(os.environ.get('CEPS_BENCH_HOSTS_N', '32')))
    if 'sigma' in parts:
        res['ceps_sigma_sweep'] = sigma_sweep(
            population, [0.01, 1e-3, 1e-4, 1e-5, 1e-6],
            int(os.environ.get('CEPS_BENCH_SIGMA_N', '10')))
    (work / 'ceps_bench.json').write_text(json.dumps(res, indent=1))
    return res


def _per_step(s: dict) -> dict:
    st = s['workers']
    return {'seconds': s['iteration_total_s'], 'plant_steps': st['plant_steps'],
            'us_per_step': 1e6 * s['iteration_total_s'] / max(1, st['plant_steps'])}


def _probe(cl: Cluster, res: dict, population: str, probe_n: int, full: bool) -> None:
    sq = paper_sigma_sq()   # the paper config's samples (their episodes' lengths set the cost)
    base = _in_process(population, probe_n, 121, 1000, sigma_sq=sq)
    # -- paper iteration probe (or the whole protocol) through one worker pair
    if full:
        s = cl.run(1, T=40, N=100, M=121, H=1000, sigma0_sq=sq, sigma_bar_sq=sq)
        res['ceps_paper_protocol_s'] = {'seconds': s['seconds'], 'measured': 'whole run',
                                        'best_J': s['best_J'], 'sigma0_sq': sq}
    s = cl.run(1, T=1, N=probe_n, M=121, H=1000, sigma0_sq=sq, sigma_bar_sq=sq)
    wall = s['iteration_total_s']
    steps = base['steps']
    if not full:
        scale = 101 / (probe_n + 1)  # variants: the samples + the mean (eval_mean)
        res['ceps_paper_protocol_s'] = {
            'seconds': wall * scale * 40,
            'measured': f'extrapolated: {probe_n} samples + the mean of one paper '
                        f'iteration (M=121, H=1000, sigma0^2 = {sq:g} as paper.yaml) through '
                        f'1 worker pair took {wall:.1f} s; x {scale:.1f} (101 variants) x 40 '
                        f'iterations',
            'probe_s': wall, 'sigma0_sq': sq}
    res['ceps_plant_steps_per_s'] = {'through_processes': steps / wall,
                                     'in_process_baseline': steps / base['wall'],
                                     'steps_probe': steps}
    res['ceps_time_split_s'] = {
        'simulation': base['simulation'], 'policy_prediction': base['policy'],
        'messaging_and_rest': max(0.0, wall - base['simulation'] - base['policy']),
        'through_processes_total': wall, 'in_process_total': base['wall'],
        'how': 'simulation and prediction timed in-process on the same episodes; '
               'messaging = process wall time - both'}


def _scaling(cl: Cluster, res: dict, h: int) -> None:
    """The same iteration on 1, 2 and 4 worker pairs."""
    scal = {str(k): _per_step(cl.run(k, T=1, N=4, M=121, H=h, eval_mean=False))
            for k in (1, 2, 4)}
    res['ceps_scaling_throughput_ratio'] = {
        'runs': scal, 'ratio': {k: scal['1']['seconds'] / v['seconds'] for k, v in scal.items()},
        'iteration': f'N=4, M=121, H={h}', 'cores': os.cpu_count()}


def _linearity(cl: Cluster, res: dict, h: int) -> None:
    """Per-iteration time as N and M double (1 worker pair)."""
    lin = {}
    for n, m in ((2, 60), (4, 60), (2, 120)):  # best of 2: the machine is shared
        runs = [_per_step(cl.run(1, T=1, N=n, M=m, H=h, eval_mean=False)) for _ in range(2)]
        lin[f'N={n},M={m}'] = min(runs, key=lambda r: r['seconds'])
    b = lin['N=2,M=60']['seconds']
    res['ceps_iteration_linearity'] = {
        'runs': lin, 'ratio_N_doubled': lin['N=4,M=60']['seconds'] / b,
        'ratio_M_doubled': lin['N=2,M=120']['seconds'] / b, 'H': h,
        'note': 'M=60 plays every other test target, M=120 every target but one: the '
                'episodes differ in length and cost, see us_per_step'}


def _gradient(cl: Cluster, res: dict, population: str, h: int) -> None:
    """Two gradient iterations (M = 121, H = h; the second plays mu and 4 line steps, all
    differentiated) in this process (first a tiny search: the numba kernels compile and fill
    the on-disk cache the policy nodes load), then through 1 worker pair; the figures are the
    second iteration's. In process, the backward pass is timed apart (the next line
    generation played without and with gradients)."""
    from dataclasses import replace

    from ceps_node.optimizers import CEPSConfig
    from ceps_node.policies import XCSFVariantPolicy, load_population
    from ceps_node.search import InProcessEvaluator, run_search, target_set, trial_targets
    model, theta0 = load_population(population)
    cfg = CEPSConfig(optimizer='gradient', step_rule='line', T=3, M=121, H=h)
    ev = InProcessEvaluator(XCSFVariantPolicy(model), trial_targets(121, target_set('test')),
                            horizon=h)
    warm = InProcessEvaluator(XCSFVariantPolicy(model), trial_targets(121, target_set('test')),
                              horizon=5)
    run_search(CEPSConfig(optimizer='gradient', step_rule='line', T=2, M=121, H=5), theta0,
               warm)   # compile
    opt = run_search(cfg, theta0, ev, max_iterations=2)
    line = opt.ask()                    # the third iteration's: mu + 4 steps, differentiated
    t0 = time.perf_counter()
    ev(replace(line, gradient=False), 1)
    play = time.perf_counter() - t0
    t0 = time.perf_counter()
    ev.gradient(line, 1)
    both = time.perf_counter() - t0
    s = cl.run(1, optimizer='gradient', step_rule='line', final='best', T=2, M=121, H=h)
    through = s['iteration_s'][1]
    res['ceps_gradient_iteration_s'] = {
        'through_processes': through, 'in_process_baseline': float(opt.iteration_s[1]),
        'ratio': through / float(opt.iteration_s[1]),
        'in_process_split': {'play_5_variants': play, 'backward_pass': max(0.0, both - play)},
        'iteration': f'the second: mu + 4 line steps, M=121, H={h}', 'D': int(theta0.size)}
    dcfg = CEPSConfig(optimizer='gradient', step_rule='distill', T=3, M=121, H=h)
    dopt = run_search(dcfg, theta0, ev, max_iterations=2, model=model)
    runs: dict[bool, list[float]] = {True: [], False: []}
    for record in DISTILL_ORDER:   # the winner from its records, or played again
        s = cl.run(1, optimizer='gradient', step_rule='distill', final='best', T=2, M=121, H=h,
                   record_winner=record)
        runs[record].append(float(s['iteration_s'][1]))
    through, replayed = float(np.mean(runs[True])), float(np.mean(runs[False]))
    base = float(dopt.iteration_s[1])
    res['ceps_distill_iteration_s'] = {
        'through_processes': through, 'in_process_baseline': base, 'ratio': through / base,
        'through_processes_winner_replayed': replayed,
        'recorded_over_replayed': through / replayed, 'runs': {
            'recorded': runs[True], 'replayed': runs[False]},
        'in_process_distill_solve': float(dopt.last['distill_s']),
        'distill_rows': int(dopt.last['distill_rows']),
        'iteration': f'the second: mu + 3 scales of the distilled step (recorded), mu '
                     f'differentiated from the records, 4 steps along each trial\'s own '
                     f'direction (8 M episodes; replayed: mu played again, 9 M), M=121, H={h}'}


DISTILL_ORDER = (False, True, True, False)
"""record_winner of the distill iterations through the processes, in turn (ABBA)."""


HOSTS_T, HOSTS_SETTLE = 6, 3
"""Iterations of each two-hosts search, and how many of them are not timed."""
HOSTS_ORDER = ('1', '2', '2', '1')
"""Hosts of the two-hosts searches, in turn: ABBA, so that a steady drift of the machine's
speed over the runs (it changes by 1.5x within minutes here) weighs on both alike."""


def two_hosts(population: str, work: Path, h: int, n: int) -> dict | str:
    """Throughput (episodes/s of a search's iterations after its first HOSTS_SETTLE, N = n,
    M = 121, H = h, T = HOSTS_T: the split has learned what each host's targets cost, and
    the sum of 3 iterations evens out the machine's scatter; plant steps/s and CPU time
    over all T) with one worker pair on one namespace-host, and with two pairs on two, each
    host pinned to its own core, in the order HOSTS_ORDER; the ratio 2 hosts over 1 is the
    1-host searches' time over the 2-host searches' (the same generations), with each
    adjacent pair's ratio beside it (`ratio_by_pair`, the scatter).
    Its baseline, `core_ceiling` (bench/core_ceiling.py): what the same two cores give the
    same episodes in process, with no messaging; `of_ceiling` = ratio / that."""
    from bench.core_ceiling import ceiling
    from tests import netns
    why = netns.unavailable()
    if why:
        return f'not run: {why}'
    cores = sorted(os.sched_getaffinity(0))
    pin = [str(cores[0]), str(cores[1 % len(cores)])]
    ceps_core = ','.join(str(c) for c in cores[2:]) or None  # a core of its own, if any left
    logs = work / 'hosts'
    logs.mkdir(exist_ok=True)
    load = [os.getloadavg()[0]]
    shm = os.environ.get('CEPS_BENCH_HOSTS_SHM', '1') != '0'
    with netns.NetnsLab(['c', 'h1', 'h2'], shm=shm) as lab:
        cl = netns.HostCluster(lab, population, logs, ceps_cores=ceps_core)
        cl.add_worker('h1', '/w0', pin[0])
        cl.add_worker('h2', '/w1', pin[1])
        cl.wait_for(['/w0', '/w1'], timeout=120)
        cl.search(dict(T=1, N=2, M=4, H=20, eval_mean=False), ['/w0', '/w1'])  # JIT, population
        it = dict(T=HOSTS_T, N=n, M=121, H=h, eval_mean=False)
        runs: dict[str, list] = {'1': [], '2': []}
        hosts = ['h1', 'h2']
        for k in HOSTS_ORDER:
            names = ['/w0', '/w1'][:int(k)]
            cpu0 = [lab.cpu_seconds(h) for h in hosts]
            ceps0, own0 = lab.cpu_seconds('c'), time.process_time()
            s = cl.search(it, names)
            its = s['iteration_s']
            t = float(sum(its[HOSTS_SETTLE:]))
            runs[k].append({
                'hosts': names, 'cores': pin[:len(names)], 'seconds': t, 'iteration_s': its,
                'episodes_per_s': (len(its) - HOSTS_SETTLE) * n * 121 / t,
                'plant_steps_per_s': s['workers']['plant_steps'] / sum(its),
                'worker_cpu_s': [lab.cpu_seconds(h) - c
                                 for h, c in zip(hosts, cpu0)][:len(names)],
                'ceps_cpu_s': lab.cpu_seconds('c') - ceps0,
                'client_cpu_s': time.process_time() - own0,
                'share_history': s['workers']['share_history']})
    seconds = {k: sum(r['seconds'] for r in rs) for k, rs in runs.items()}
    ratio = seconds['1'] / seconds['2']
    cut = runs['2'][-1]['share_history'][-1]['/w0'][0]   # rows of /w0 in the last iteration
    top = ceiling(population, n, h, pin, cut=cut) if len(cores) > 1 else None
    eps = {k: len(rs) * (HOSTS_T - HOSTS_SETTLE) * n * 121 / seconds[k] for k, rs in runs.items()}
    return {'ratio': ratio, 'runs': runs, 'order': list(HOSTS_ORDER),
            'ratio_by_pair': [a['seconds'] / b['seconds']
                              for a, b in zip(runs['1'], runs['2'])],
            'episodes_per_s': eps,
            'core_ceiling': top, 'of_ceiling': ratio / top['ratio'] if top else None,
            'episodes_per_s_per_host': {k: e / int(k) for k, e in eps.items()},
            'iteration': f'N={n}, M=121, H={h}, eval_mean false; T={HOSTS_T}, timed: iterations '
                         f'{HOSTS_SETTLE + 1}-{HOSTS_T} (the ceiling: the first generation)',
            'ceps_core': ceps_core,
            'dds': ('Fast DDS, the project profile: shared memory within a host (each its own '
                    '/dev/shm), UDPv4 between hosts' if shm else
                    'Fast DDS UDPv4 only (XCSF_ARM_DDS_PROFILE=udp)') +
                   ', SUBNET discovery + ROS_STATIC_PEERS, a veth cable per host to a bridge',
            'cores': len(cores),
            'load_average_1min': {'before': load[0], 'after': os.getloadavg()[0],
                                  'note': 'above ~0.5 per core other work shares the pinned '
                                          'cores: the ratio is then indicative only (compare '
                                          'worker_cpu_s, CPU time of each host\'s pair, with '
                                          'seconds)'}}
