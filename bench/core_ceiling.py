"""What two cores of this machine give at best for the two-host bench's work: the same
episodes played in process, with no messaging, on one core alone and split over two
processes pinned to two cores at once (the baseline of `ceps_two_hosts_throughput_ratio`).

    python -m bench.core_ceiling --population P --n 32 --h 300 --rows 0:1936

plays rows [lo, hi) (in the distributed evaluator's order, search.by_trial) of
one CEPS iteration (N = n samples, M = 121 test targets, H = h, eval_mean off, the ceps
node's default sigma) in this process, after a warm-up play of one episode per target
(their match tables built, as a worker's are after its first iteration), and prints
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


def play_part(population: str, n: int, h: int, lo: int, hi: int) -> dict:
    from bench.ceps import first_generation
    from ceps_node.search import by_trial, request_table
    ev, gen, opt = first_generation(population, N=n, M=121, H=h, seed=0, eval_mean=False)
    rows = by_trial(request_table(gen, ev.q_trials, opt.noise_seed), 121)[lo:hi]
    _, first = np.unique(rows[:, 0].astype(np.int64) % 121, return_index=True)
    ev.play(rows[first], gen)   # one episode per target: its match tables built, as a
    # worker's are after its first iteration
    t0, c0 = time.perf_counter(), time.process_time()
    ev.play(rows, gen)
    return {'wall': time.perf_counter() - t0, 'cpu': time.process_time() - c0,
            'episodes': len(rows)}


def _start(population: str, n: int, h: int, lo: int, hi: int, core: str):
    env = {**os.environ, 'NUMBA_NUM_THREADS': '1'}
    return subprocess.Popen(['taskset', '-c', core, sys.executable, '-m', 'bench.core_ceiling',
                             '--population', population, '--n', str(n), '--h', str(h),
                             '--rows', f'{lo}:{hi}'],
                            stdout=subprocess.PIPE, text=True, env=env, cwd=ROOT)


def _results(procs) -> list[dict]:
    out = []
    for p in procs:
        got, _ = p.communicate(timeout=1800)
        if p.returncode:
            raise RuntimeError(f"bench.core_ceiling exited with {p.returncode}")
        out.append(json.loads(got.strip().splitlines()[-1]))
    return out


def ceiling(population: str, n: int, h: int, cores: list[str], cut: int | None = None,
            repeats: int = 2) -> dict:
    """Best of `repeats`: all E = 121 n episodes on cores[0] alone, then rows [0, cut) on
    cores[0] and [cut, E) on cores[1] at once (cut: the distributed run's split; E / 2 and
    the split's own ratio `ratio_even_split` beside it); ratio = alone wall / the slower
    part's wall."""
    E = 121 * n
    alone = min((_results([_start(population, n, h, 0, E, cores[0])])[0]
                 for _ in range(repeats)), key=lambda r: r['wall'])

    def together(c: int) -> list[dict]:
        return min((_results([_start(population, n, h, 0, c, cores[0]),
                              _start(population, n, h, c, E, cores[1])])
                    for _ in range(repeats)), key=lambda rs: max(r['wall'] for r in rs))
    half = E // 2
    both = together(half if cut is None else int(cut))
    even = both if cut in (None, half) else together(half)
    return {'ratio': alone['wall'] / max(r['wall'] for r in both),
            'ratio_even_split': alone['wall'] / max(r['wall'] for r in even),
            'alone': alone, 'together': both, 'cores': cores[:2],
            'how': 'the same episodes in process (no ROS), NUMBA_NUM_THREADS=1, taskset; '
                   'alone: every episode on one core; together: the distributed run\'s split '
                   '(rows in search.by_trial order), one part on each core at once'}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--population', required=True)
    ap.add_argument('--n', type=int, default=32)
    ap.add_argument('--h', type=int, default=300)
    ap.add_argument('--rows', default='', help='LO:HI, rows in search.by_trial order '
                                                   '(default: all)')
    a = ap.parse_args(argv)
    try:
        lo, hi = (int(v) for v in a.rows.split(':')) if a.rows else (0, 121 * a.n)
    except ValueError:
        ap.error(f"--rows wants LO:HI (integers), got {a.rows!r}")
    if not 0 <= lo < hi <= 121 * a.n:
        ap.error(f"--rows {lo}:{hi} is not a range of the {121 * a.n} rows")
    print(json.dumps(play_part(a.population, a.n, a.h, lo, hi)), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
