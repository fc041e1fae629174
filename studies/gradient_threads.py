"""Where the gradient search's time goes through the processes: a worker's threads
(docs/ceps_node.md).

    python studies/gradient_threads.py --population P [--t 2] [--repeats 2]

The distill rule's iterations (M = 121, H = 1000, the gradient's defaults, leak 0.1,
criterion protect) on one population, played in turn (ABAB: the machine's speed drifts
by 1.5x within minutes) by
- `in_process`: this process's evaluator, numba on every core, and `in_process_1` on one
  thread (a child process with NUMBA_NUM_THREADS=1);
- `pair`: one worker pair and a ceps node, as the experiment runs them;
- `pair_serial_policy`: the same, the xcsf_policy node with NUMBA_NUM_THREADS=1;
- `pair_passive`: every node with OMP_WAIT_POLICY=PASSIVE (OpenMP threads sleep at once);
- `two_serial_pairs`: two worker pairs, each policy on one thread.
Prints one JSON row per run: iteration times [s], their mean, and best J (the runs of one
population are the same search: best J must agree). Needs the project's environment
(`. ros_ws/env.sh`); sets its own ROS_DOMAIN_ID unless one is set.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))   # bench, tests.support, when run as a script

SEARCH = dict(optimizer='gradient', M=121, H=1000, leak=0.1, criterion='protect')
PAIRS = {   # mode: (worker pairs, env of the xcsf_policy node, env of every node)
    'pair': (1, {}, {}),
    'pair_serial_policy': (1, {'NUMBA_NUM_THREADS': '1'}, {}),
    'pair_passive': (1, {}, {'OMP_WAIT_POLICY': 'PASSIVE'}),
    'two_serial_pairs': (2, {'NUMBA_NUM_THREADS': '1'}, {}),
}
MODES = ('in_process', 'in_process_1', *PAIRS)


def in_process(population: str, T: int) -> dict:
    """T iterations of the search in this process: iteration times and best J."""
    from ceps_node.optimizers import CEPSConfig
    from ceps_node.policies import XCSFVariantPolicy, load_population
    from ceps_node.search import InProcessEvaluator, run_search, target_set, trial_targets
    model, theta0 = load_population(population)
    def search(H: int, T: int):
        ev = InProcessEvaluator(XCSFVariantPolicy(model),
                                trial_targets(SEARCH['M'], target_set('test')), horizon=H)
        return run_search(CEPSConfig(T=T, final='best', **{**SEARCH, 'H': H}), theta0, ev,
                          model=model)
    search(5, 1)   # the kernels compile before the timed search
    opt = search(SEARCH['H'], T)
    return {'iteration_s': [float(x) for x in opt.iteration_s], 'best_J': float(opt.best_J)}


def through_pairs(population: str, T: int, mode: str) -> dict:
    """T iterations through the processes as PAIRS[mode] says."""
    from bench.ceps import Cluster
    k, policy_env, every_env = PAIRS[mode]
    env = {exe: {**every_env, **(policy_env if exe == 'xcsf_policy' else {})}
           for exe in ('arm_sim', 'xcsf_policy', 'ceps')}
    cl = Cluster(population, Path(tempfile.mkdtemp(prefix='gradient_threads_')), env)
    try:
        s = cl.run(k, T=T, final='best', **SEARCH)
    finally:
        cl.close()
    return {'iteration_s': [float(x) for x in s['iteration_s']], 'best_J': float(s['best_J'])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--population', required=True, help='a population file (.npz)')
    ap.add_argument('--t', type=int, default=2, help='iterations per run')
    ap.add_argument('--repeats', type=int, default=2, help='runs of each mode (in turn)')
    ap.add_argument('--modes', nargs='+', default=list(MODES), choices=MODES)
    ap.add_argument('--child', choices=MODES, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.t < 1 or a.repeats < 1:
        ap.error('--t and --repeats must be at least 1')
    if not Path(a.population).is_file():
        ap.error(f'no population file {a.population}')
    if a.child:   # one in-process run, in a child with its own numba threads
        print('ROW ' + json.dumps(in_process(a.population, a.t)), flush=True)
        return
    os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 50))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    import rclpy
    rclpy.init()
    for rep in range(a.repeats):
        for mode in a.modes:
            t0 = time.perf_counter()
            if mode.startswith('in_process'):
                env = {**os.environ, **({'NUMBA_NUM_THREADS': '1'} if mode == 'in_process_1'
                                        else {})}
                out = subprocess.run([sys.executable, __file__, '--population', a.population,
                                      '--t', str(a.t), '--child', mode], env=env, cwd=ROOT,
                                     capture_output=True, text=True, check=True).stdout
                row = json.loads(next(x for x in out.splitlines() if x.startswith('ROW '))[4:])
            else:
                row = through_pairs(a.population, a.t, mode)
            it = row['iteration_s']
            print(json.dumps({'mode': mode, 'repeat': rep,
                              'iteration_s': [round(x, 2) for x in it],
                              'mean_s': round(sum(it) / len(it), 2),
                              'best_J': round(row['best_J'], 3),
                              'wall_s': round(time.perf_counter() - t0, 1)}), flush=True)


if __name__ == '__main__':
    main()
