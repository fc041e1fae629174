"""What two cores of this machine give at best for the two-host bench's work: the same
episodes played in process, with no messaging, on one core alone and split over two
processes pinned to two cores at once (the baseline of `ceps_two_hosts_throughput_ratio`).

    python -m bench.core_ceiling --population P --n 32 --h 300 --part 0 --of 2

plays part `part` of `of` (the distributed evaluator's split: search.by_trial, then equal parts) of
one CEPS iteration (N = n samples, M = 121 test targets, H = h, eval_mean off, the ceps
node's default sigma) in this process, after a tiny warm-up play, and prints
{"wall": seconds, "episodes": E, "cpu": seconds} as JSON. `ceiling()` runs it under taskset.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def play_part(population: str, n: int, h: int, part: int, of: int) -> dict:
    from ceps_node.optimizers import CEPS, CEPSConfig
    from ceps_node.policies import XCSFVariantPolicy, load_population
    from ceps_node.search import (InProcessEvaluator, by_trial, request_table, target_set,
                                  trial_targets)
    model, theta0 = load_population(population)
    opt = CEPS(CEPSConfig(T=1, N=n, M=121, H=h, seed=0, eval_mean=False), theta0)
    ev = InProcessEvaluator(XCSFVariantPolicy(model), trial_targets(121, target_set('test')),
                            horizon=h)
    gen = opt.ask()
    rows = np.array_split(by_trial(request_table(gen, ev.q_trials, opt.noise_seed), 121),
                          of)[part]
    ev.play(rows[:2], gen)   # kernels loaded, population ready
    t0, c0 = time.perf_counter(), time.process_time()
    ev.play(rows, gen)
    return {'wall': time.perf_counter() - t0, 'cpu': time.process_time() - c0,
            'episodes': len(rows)}


def _start(population: str, n: int, h: int, part: int, of: int, core: str):
    env = {**os.environ, 'NUMBA_NUM_THREADS': '1'}
    return subprocess.Popen(['taskset', '-c', core, sys.executable, '-m', 'bench.core_ceiling',
                             '--population', population, '--n', str(n), '--h', str(h),
                             '--part', str(part), '--of', str(of)],
                            stdout=subprocess.PIPE, text=True, env=env, cwd=ROOT)


def _results(procs) -> list[dict]:
    out = []
    for p in procs:
        got, _ = p.communicate(timeout=1800)
        if p.returncode:
            raise RuntimeError(f"bench.core_ceiling exited with {p.returncode}")
        out.append(json.loads(got.strip().splitlines()[-1]))
    return out


def ceiling(population: str, n: int, h: int, cores: list[str], repeats: int = 2) -> dict:
    """Best of `repeats`: all episodes on cores[0] alone, then half each on cores[0] and
    cores[1] at once; ratio = alone wall / the slower half's wall."""
    alone = min((_results([_start(population, n, h, 0, 1, cores[0])])[0]
                 for _ in range(repeats)), key=lambda r: r['wall'])
    both = min((_results([_start(population, n, h, k, 2, cores[k]) for k in (0, 1)])
                for _ in range(repeats)), key=lambda rs: max(r['wall'] for r in rs))
    return {'ratio': alone['wall'] / max(r['wall'] for r in both), 'alone': alone,
            'together': both, 'cores': cores[:2],
            'how': 'the same episodes in process (no ROS), NUMBA_NUM_THREADS=1, taskset; '
                   'alone: every episode on one core; together: half on each core at once'}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--population', required=True)
    ap.add_argument('--n', type=int, default=32)
    ap.add_argument('--h', type=int, default=300)
    ap.add_argument('--part', type=int, default=0)
    ap.add_argument('--of', type=int, default=1)
    a = ap.parse_args(argv)
    print(json.dumps(play_part(a.population, a.n, a.h, a.part, a.of)), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
