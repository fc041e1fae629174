"""Does a recorder of batch states lose messages through the processes? (issue 19: the DAgger
stage labels states it recorded.)

    python studies/recording_loss.py POPULATION [POPULATION ...] [--plays 5]
                                     [--depths 100 1000] [--graces 0 5] [--out DIR]

For each arm/batch/states history depth (arm_sim `batch_states_depth`) and population file
(an XCSF population, e.g. the cache's xcsf-*.npz of `make experiment
CONFIG=ros_ws/config/dagger.yaml`), starts arm_sim (lock-step, H = 1000, noise 0.02) and an
xcsf_policy in their own processes and plays the request of the DAgger stage's round 1
(dagger.yaml: 40 targets uniform over the joint box, seed 0, every episode recorded) `plays`
times, one play each (SystemDriver._play: no replay; the driver waits `grace` seconds at
most after the results for states still on their way, driver.RECORD_GRACE_S), counting the
episodes whose recording misses a step and the rows lost. Writes OUT/table.md and OUT/study.json. Run it on an idle
machine: the loss depends on how far the recorder falls behind.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from ceps_node import driver as driver_module  # noqa: E402
from ceps_node.driver import SystemDriver, by_episode, incomplete  # noqa: E402
from tests.support import NodeProcess  # noqa: E402
from xcsf_policy_node.run_selection import workspace_targets  # noqa: E402

TARGETS, SEED, ROUND = 40, 0, 1   # dagger.yaml's round 1


def plays(population: str, depth: int, grace: float, n: int, logs: Path) -> list[dict]:
    """n plays of the round-1 request on a fresh arm_sim of history `depth`, the driver
    waiting `grace` s at most for late states."""
    driver_module.RECORD_GRACE_S = grace
    procs = [NodeProcess('arm_sim_node', 'arm_sim', '--ros-args', '-r', '__ns:=/rec',
                         '-p', 'mode:=lockstep', '-p', 'horizon:=1000', '-p', 'noise_std:=0.02',
                         '-p', f'batch_states_depth:={depth}', log=logs / f'sim_{depth}.log'),
             NodeProcess('xcsf_policy_node', 'xcsf_policy', '--ros-args', '-r', '__ns:=/rec',
                         '-p', f'population_file:={population}', log=logs / f'pol_{depth}.log')]
    drv = SystemDriver('recording_study')
    out = []
    try:
        q = workspace_targets(TARGETS, 1000 * SEED + ROUND)
        ids = np.arange(TARGETS) + 1_000_000 * ROUND
        req = np.column_stack([ids, np.full(TARGETS, 30_000 + 1000 * SEED + ROUND), q])
        for k in range(n):
            blocks: list = []
            t0 = time.monotonic()
            table = drv._play('/rec', req, ids, blocks, 600.0, None)
            rows = by_episode(blocks)
            short = incomplete(rows, table, ids)
            steps = dict(zip(table[:, 0].astype(int), table[:, 3].astype(int)))
            lost = int(sum(steps[i] - len(rows.get(i, ())) for i in short))
            out.append({'play': k, 'seconds': round(time.monotonic() - t0, 2),
                        'J': float(table[:, 1].mean()), 'incomplete': len(short), 'lost_rows': lost})
            print(f"depth {depth}, grace {grace} s, {Path(population).name}, play {k}: "
                  f"{out[-1]}", flush=True)
    finally:
        drv.close()
        for p in procs:
            p.stop()
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('populations', nargs='+')
    ap.add_argument('--plays', type=int, default=5)
    ap.add_argument('--depths', type=int, nargs='+', default=[100, 1000])
    ap.add_argument('--graces', type=float, nargs='+', default=[0.0, 5.0])
    ap.add_argument('--out', default='results/recording_loss')
    a = ap.parse_args(argv)
    out = Path(a.out)
    (out / 'logs').mkdir(parents=True, exist_ok=True)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    res = {f'{d} {g}': {Path(p).name: plays(p, d, g, a.plays, out / 'logs')
                        for p in a.populations} for d in a.depths for g in a.graces}
    lines = ['| states history | wait for late states | plays | plays that lost states | '
             'episodes incomplete (of 40 a play) | rows lost |', '|---|---|---|---|---|---|']
    for key, by_pop in res.items():
        d, g = key.split()
        every = [r for rs in by_pop.values() for r in rs]
        lines.append(f"| {d} | {float(g):g} s | {len(every)} | "
                     f"{sum(r['incomplete'] > 0 for r in every)} | "
                     f"{sum(r['incomplete'] for r in every)} | {sum(r['lost_rows'] for r in every)} |")
    (out / 'table.md').write_text('\n'.join(lines) + '\n')
    (out / 'study.json').write_text(json.dumps({'plays': res, 'populations': [
        Path(p).name for p in a.populations]}, indent=1))
    print('\n'.join(lines))


if __name__ == '__main__':
    main()
