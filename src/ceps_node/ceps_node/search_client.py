"""Run one policy search on a running ceps node and wait for it (`ros2 run ceps_node search`).

    ros2 run ceps_node search --set T=2 --set N=4 --set population_file:=pop.npz \
        [--workers /w0,/w1] [--summary out.json] [--timeout 3600]

sets the given parameters of /ceps (values parsed as YAML: 4, 0.01, true, [a, b]), calls
/ceps/start, polls /ceps/status until the run is done, failed or stopped, and prints (or
writes) the summary as JSON, with the workers the run used. `--workers` names the worker
namespaces; without it the ceps node keeps its own `workers` parameter (by default: every
namespace with an arm_sim and an xcsf_policy node, on any host of the ROS domain).
Exit status 0 when the run is done, 1 otherwise (the reason on stderr).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import yaml

from .driver import DriverError, SystemDriver


def run_search(drv: SystemDriver, params: dict, workers: list[str] | None = None,
               timeout: float = 3600.0, start_timeout: float = 120.0,
               node: str = '/ceps') -> dict:
    """Set `params` (and `workers`, when given) on the ceps node, start a run and wait for it;
    returns its summary with 'workers_used' and 'iteration_total_s' (seconds of the
    iterations, without start-up and checkpoints). DriverError when the run does not finish
    (its state and error in the message) or its workers are not `workers`."""
    drv.set_parameters(node, {**params, **({'workers': list(workers)} if workers else {})})
    end = time.monotonic() + start_timeout
    while True:   # the workers may still be loading their population
        try:
            drv.trigger(f'{node}/start', idempotent=False)
            break
        except DriverError:
            if time.monotonic() > end:
                raise
            time.sleep(1.0)
    st: dict = {}
    end = time.monotonic() + timeout
    while st.get('state') not in ('done', 'failed', 'stopped'):
        if time.monotonic() > end:
            raise DriverError(f"the search did not finish within {timeout:.0f} s: {st}")
        time.sleep(0.5)
        st = drv.trigger(f'{node}/status')
    if st['state'] != 'done':
        raise DriverError(f"the search {st['state']}: {st.get('error')}")
    used = st['stats']['workers']
    if workers and sorted(used) != sorted(workers):
        raise DriverError(f"the run used workers {used}, not {list(workers)}")
    s = drv.trigger(f'{node}/summary')
    s['workers_used'] = used
    s['iteration_total_s'] = float(sum(s.get('iteration_s', [])))
    return s


def parse_set(items: list[str]) -> dict:
    """['T=2', 'population_file:=p.npz'] -> {'T': 2, 'population_file': 'p.npz'}."""
    out = {}
    for it in items:
        k, sep, v = it.replace(':=', '=', 1).partition('=')
        if not sep or not k.strip():
            raise ValueError(f"--set {it!r}: expected NAME=VALUE")
        out[k.strip()] = yaml.safe_load(v) if v.strip() else ''
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                    help='a parameter of the ceps node for this run (repeatable)')
    ap.add_argument('--workers', default='', help='comma-separated worker namespaces')
    ap.add_argument('--summary', type=Path, help='write the summary JSON here (else stdout)')
    ap.add_argument('--timeout', type=float, default=3600.0, help='seconds for the whole run')
    ap.add_argument('--node', default='/ceps', help='the ceps node (default /ceps)')
    args = ap.parse_args(argv)
    try:
        params = parse_set(args.set)
    except (ValueError, yaml.YAMLError) as e:
        print(f"search: {e}", file=sys.stderr)
        return 2
    workers = [w.strip() for w in args.workers.split(',') if w.strip()] or None
    drv = SystemDriver('ceps_search_client')
    try:
        s = run_search(drv, params, workers, args.timeout, node=args.node)
    except DriverError as e:
        print(f"search: {e}", file=sys.stderr)
        return 1
    finally:
        drv.close()
    text = json.dumps(s, indent=1)
    if args.summary:
        args.summary.write_text(text)
        print(f"search done: best J {s.get('best_J')}, workers {s['workers_used']}; summary in "
              f"{args.summary}", file=sys.stderr)
    else:
        print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
