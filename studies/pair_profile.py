"""Where a lock-step step's time goes in one worker pair (docs/ceps_node.md).

    python studies/pair_profile.py --population P [--n 16] [--t 3] [--core 1]

Starts arm_sim and xcsf_policy (namespace /w0) pinned to one core, with their batch
callbacks timed (arm_sim: `BatchEndpoint.on_command`, the plant step inside it;
xcsf_policy: `on_batch_states`, the prediction inside it), a ceps node, and runs a
search of T iterations (N = n, M = 121, H = 300, no mean) after a tiny warm-up one.
Prints the search's iteration times and, per node, calls, wall and CPU time of the
callback, and the time of the work inside it, all in seconds over the whole run.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))   # tests.support, when run as a script


def timed_node(which: str) -> int:
    """Run one node with its batch callback timed; prints the totals at exit (SIGINT)."""
    tot = {'calls': 0, 'wall': 0.0, 'cpu': 0.0, 'inner': 0.0}

    def timed(f, key=None):
        def g(*a, **k):
            w, c = time.perf_counter(), time.thread_time()
            try:
                return f(*a, **k)
            finally:
                if key:
                    tot[key] += time.perf_counter() - w
                else:
                    tot['calls'] += 1
                    tot['wall'] += time.perf_counter() - w
                    tot['cpu'] += time.thread_time() - c
        return g
    if which == 'policy':
        from xcsf_policy_node import node as m
        from xcsf_policy_node import policy
        m.XCSFPolicyNode.on_batch_states = timed(m.XCSFPolicyNode.on_batch_states)
        policy.XCSFPolicy.actions = timed(policy.XCSFPolicy.actions, 'inner')
    else:
        from arm_sim_node import batch_endpoint, sim_core
        from arm_sim_node import node as m
        batch_endpoint.BatchEndpoint.on_command = timed(batch_endpoint.BatchEndpoint.on_command)
        sim_core.BatchSession.step = timed(sim_core.BatchSession.step, 'inner')
    try:
        m.main()
    finally:
        print('TOTALS ' + json.dumps({'node': which, **tot,
                                      'process_cpu': time.process_time()}), flush=True)
    return 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--population', required=True, help='a population file (.npz)')
    ap.add_argument('--n', type=int, default=16)
    ap.add_argument('--t', type=int, default=3)
    ap.add_argument('--core', default='1')
    ap.add_argument('--node', choices=['sim', 'policy'], help=argparse.SUPPRESS)
    a, rest = ap.parse_known_args()
    if a.node:
        sys.argv = [sys.argv[0], *rest]
        sys.exit(timed_node(a.node))
    from ceps_node.driver import SystemDriver
    from ceps_node.search_client import run_search
    from tests.support import NodeProcess
    work = Path(tempfile.mkdtemp(prefix='pair_profile_'))
    env = {**os.environ, 'NUMBA_NUM_THREADS': '1'}
    me = ['taskset', '-c', a.core, sys.executable, __file__, '--population', a.population]
    logs = {k: work / f'{k}.log' for k in ('sim', 'policy')}
    procs = [subprocess.Popen(me + ['--node', 'sim', '--ros-args', '-r', '__ns:=/w0', '-p',
                                    'mode:=lockstep'], stdout=logs['sim'].open('w'),
                              stderr=subprocess.STDOUT, env=env, cwd=ROOT, start_new_session=True),
             subprocess.Popen(me + ['--node', 'policy', '--ros-args', '-r', '__ns:=/w0', '-p',
                                    'use_generation:=true', '-p',
                                    f'population_file:={a.population}'],
                              stdout=logs['policy'].open('w'), stderr=subprocess.STDOUT,
                              env=env, cwd=ROOT, start_new_session=True)]
    drv = SystemDriver('pair_profile')
    ceps = None
    try:
        drv.trigger('/w0/xcsf_policy/info', timeout=120)
        drv.trigger('/w0/arm_sim/stats', timeout=120)
        ceps = NodeProcess('ceps_node', 'ceps', '--ros-args', '-p',
                           f'population_file:={a.population}', log=work / 'ceps.log')
        run_search(drv, dict(T=1, N=2, M=2, H=20, eval_mean=False,
                             output_dir=str(work / 'warm'), resume=False), ['/w0'])
        s = run_search(drv, dict(T=a.t, N=a.n, M=121, H=300, eval_mean=False,
                                 output_dir=str(work / 'run'), resume=False), ['/w0'])
        print(json.dumps({'iteration_s': s['iteration_s'], 'rows': 121 * a.n}))
    finally:
        if ceps is not None:
            ceps.stop()
        for p in procs:
            os.killpg(p.pid, signal.SIGINT)
        for p in procs:
            p.wait(30)
        drv.close()
    for log in logs.values():
        for line in log.read_text().splitlines():
            if line.startswith('TOTALS '):
                print(line[7:])


if __name__ == '__main__':
    main()
