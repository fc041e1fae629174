"""`make bench`: run every benchmark section, each with its baseline measured in the same
run, and write bench/results.json (keys of DESIGN.md section 5; `_machine`: the machine
and commit of the latest run, `_sections`: when and at which commit each section last ran,
and the keys that run wrote: a partial run, e.g. CEPS_BENCH_PARTS=hosts, leaves the others'
figures as an earlier run measured them).
The file is committed: the README's speed table quotes it.

A section is a module bench/<name>.py with `run() -> dict` (its keys merge into the
results) and optionally TARGETS = {key: 'human-readable target'}. A section that fails
records why under each of its keys and the others still run.
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
import traceback
from pathlib import Path

from ceps_node.provenance import commit, machine

SECTIONS = ['plant', 'sim_node', 'qops', 'xcsf', 'ceps']
OUT = Path(__file__).resolve().parent / 'results.json'


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('sections', nargs='*', default=SECTIONS, help=f'subset of {SECTIONS}')
    args = ap.parse_args(argv)
    results = json.loads(OUT.read_text()) if OUT.exists() else {}
    results['_machine'] = {**machine(), 'commit': commit()['sha']}
    for name in args.sections:
        t0 = time.perf_counter()
        print(f'== bench {name}', flush=True)
        try:
            mod = importlib.import_module(f'bench.{name}')
        except ModuleNotFoundError as e:
            results[f'_{name}'] = f'not run: {e}'
            print(f'   skipped: {e}', flush=True)
            continue
        try:
            res = mod.run()
        except Exception as e:  # a broken section must not hide the others
            traceback.print_exc()
            res = {k: f'failed: {e!r}' for k in getattr(mod, 'TARGETS', {name: None})}
        targets = getattr(mod, 'TARGETS', {})
        for k, v in res.items():
            results[k] = v
            tgt = f'   (target: {targets[k]})' if k in targets else ''
            print(f'   {k}: {json.dumps(v)}{tgt}', flush=True)
        results.setdefault('_sections', {})[name] = {   # when each section last ran
            'date': time.strftime('%Y-%m-%d %H:%M:%S'), 'commit': results['_machine']['commit'],
            'seconds': round(time.perf_counter() - t0, 1), 'keys': sorted(res)}
        print(f'   [{time.perf_counter() - t0:.1f} s]', flush=True)
        OUT.write_text(json.dumps(results, indent=2, sort_keys=True) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
