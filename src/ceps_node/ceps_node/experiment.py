"""`make experiment`: the paper's two experiments, every node its own process.

    python -m ceps_node.experiment --config ros_ws/config/default.yaml [--name N] [--fresh]

Stages (each cached in results/<name>/cache/ by the settings it depends on):
1. QOPS demonstrations of the learning and test targets (qops drives arm_sim /w0 over the
   batch topics; ~/record_demonstrations);
2. XCSF training on the learning demonstrations (xcsf_policy /w0 ~/train);
3. the XCSF policy on the test targets (xcsf_policy drives arm_sim /w0, batch topics), on
   eval_repeats noise draws of every episode (Table 1: the first draw);
4. CEPS (or sep-CMA-ES) on the test targets through every worker /w0.. (ceps ~/start);
5. the CEPS policy on the same test episodes;
then results/<name>/report.json, table1.md and the figures. Every process started is
stopped at the end, on Ctrl-C and when one of them dies.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
from rclpy.executors import ExternalShutdownException

from arm_sim_node.plant import forward_kinematics
from arm_sim_node.task import learning_targets, reduced_indices, test_targets
from qops_node import dataset as demos

from . import figures, report
from .driver import DriverError, SystemDriver
from .experiment_config import Config, load_config, node_parameters
from .faults import (SearchWatch, arm_in_node, disarm_in_node, parse_kill,
                     remember_search)
from .launcher import Launcher, NodeDied, NodeSpec, workspace_root
from .optimizers import resolve_final
from .params import ceps_defaults
from .provenance import commit, machine
from .stage_outputs import (policy_trajectories, seed_run, training_line, training_seeds,
                            trajectories, wall_timings)


class Stage:
    """Prints a stage's progress (elapsed time every 15 s) and checks the processes."""

    def __init__(self, name: str, launch: Launcher):
        self.name, self.launch, self.t0, self.last = name, launch, time.monotonic(), 0.0

    def __enter__(self) -> 'Stage':
        print(f"[experiment] {self.name} ...", flush=True)
        return self

    def check(self) -> None:
        self.launch.check()
        el = time.monotonic() - self.t0
        if el - self.last >= 15.0:
            self.last = el
            print(f"[experiment]   {self.name}: {el:.0f} s", flush=True)

    def follow(self, messages: list, line: Callable[[dict], str | None]) -> Callable[[], None]:
        """A check() that also prints line(msg) for each new message (None: skipped)."""
        shown = [0]

        def check() -> None:
            self.check()
            for msg in messages[shown[0]:]:
                text = line(msg) if isinstance(msg, dict) else None
                if text:
                    print(f"[experiment]   {self.name}: {text}", flush=True)
            shown[0] = len(messages)
        return check

    @property
    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    def __exit__(self, exc_type, *_) -> None:
        if exc_type is None:
            print(f"[experiment] {self.name}: done in {self.elapsed:.1f} s", flush=True)


@dataclass
class SearchRun:
    """A finished search of the ceps node (Pipeline.run_ceps), cached or just run."""
    population: Path                   # the policy it returns, population_ceps_<final>.npz
    history: list = field(default_factory=list)    # [{best_J, mean_J}] per iteration
    timings: dict = field(default_factory=dict)    # {ceps_total [s], ceps_total_estimated}
    faults: dict = field(default_factory=dict)     # fault counts (faults.json)
    selection: dict | None = None      # final 'select': the candidates played (summary.json)

    @property
    def seconds(self) -> float | None:
        return self.timings.get('ceps_total')


class Pipeline:
    def __init__(self, cfg: Config, out: Path, launch: Launcher, drv: SystemDriver):
        self.cfg, self.out, self.launch, self.drv = cfg, out, launch, drv
        self.e = cfg.experiment
        self.cache = out / 'cache'
        self.cache.mkdir(parents=True, exist_ok=True)
        self.timeout = self.e.stage_timeout_s
        self.timings: dict[str, float] = {}
        self.cached: list[str] = []       # stage outputs recalled from the cache
        self.test = test_targets()
        self.learning = learning_targets(self.e.learning_seed)

    def remember(self, output: Path, timings: dict, keep: bool = True) -> None:
        """Mark a stage output complete, with its timings (sidecar JSON; keep: also into
        self.timings)."""
        if keep:
            self.timings.update(timings)
        output.with_suffix('.json').write_text(json.dumps(timings))

    def recall(self, output: Path, keep: bool = True) -> bool:
        """True if a stage output is cached and complete (keep: its timings restored into
        self.timings)."""
        side = output.with_suffix('.json')
        if not (output.exists() and side.exists()):
            return False
        if keep:
            self.timings.update(json.loads(side.read_text()))
        self.cached.append(output.name)
        print(f"[experiment] cached: {output.name}", flush=True)
        return True

    # -- processes
    def start_nodes(self) -> None:
        self.refuse_if_taken()
        pf = [str(self.cfg.params_file(self.out))]
        for k in range(self.e.workers):   # workers and ceps respawn during the CEPS stage
            ns = f'/w{k}'
            self.launch.start(NodeSpec('arm_sim_node', 'arm_sim', namespace=ns, params_files=pf,
                                       parameters={'mode': 'lockstep'}, respawn=True))
            self.launch.start(NodeSpec('xcsf_policy_node', 'xcsf_policy', namespace=ns,
                                       params_files=pf, respawn=True))
        self.launch.start(NodeSpec('qops_node', 'qops', namespace='/w0', params_files=pf,
                                   parameters={'start_active': False}))
        remote = ['/' + w.strip('/') for w in self.e.remote_workers]   # other hosts' workers
        self.launch.start(NodeSpec('ceps_node', 'ceps', params_files=pf, respawn=True, parameters={
            'workers': [f'/w{k}' for k in range(self.e.workers)] + remote}))

    def refuse_if_taken(self, listen_s: float = 4.0) -> None:
        """DriverError if nodes with the names this pipeline starts already run in this ROS
        domain (another experiment or a bench): their services would answer our calls.
        Listens to discovery for listen_s (less when one is seen)."""
        ours = {f'/w{k}/{n}' for k in range(self.e.workers) for n in ('arm_sim', 'xcsf_policy')}
        ours |= {'/w0/qops', '/ceps'}

        def taken() -> list[str]:
            seen = {(ns.rstrip('/') + '/' + name) for name, ns in
                    self.drv.node.get_node_names_and_namespaces()}
            return sorted(ours & seen)
        self.drv.spin_until(lambda: bool(taken()), listen_s, '', quiet=True)
        if taken():
            raise DriverError(f"nodes {taken()} already run in ROS domain "
                              f"{os.environ.get('ROS_DOMAIN_ID', '0')}: stop them, or run the "
                              "experiment in another domain (ROS_DOMAIN_ID=N)")

    def control(self, who: str) -> None:
        """Make `who` ('qops' or 'xcsf_policy') the only active controller of /w0."""
        other = 'xcsf_policy' if who == 'qops' else 'qops'
        self.drv.set_bool(f'/w0/{other}/active', False)
        self.drv.set_bool(f'/w0/{who}/active', True)

    # -- stages
    def demonstrations(self, which: str, demo_seed: int | None = None) -> tuple[Path, demos.Dataset]:
        """QOPS demonstrations of the learning or test targets, recorded through /w0. The
        learning set may use its own noise and repeats (experiment.demo_noise_std,
        demo_repeats) and noise seed (default experiment.demo_seed); the test set is always
        one episode per target at arm_sim's noise."""
        demo_seed = self.e.demo_seed if demo_seed is None else demo_seed
        q = self.cfg.node('qops')
        sim_noise = float(self.cfg.node('arm_sim').get('noise_std', 0.02))
        learning = which == 'learning'
        noise = sim_noise if not learning or self.e.demo_noise_std is None \
            else float(self.e.demo_noise_std)
        repeats = self.e.demo_repeats if learning else 1
        extra = () if (noise, repeats) == (sim_noise, 1) else (noise, repeats)  # old keys stay
        key = self.cfg.key(f'demos_{which}', q, sim_noise, self.e.learning_seed,
                           demo_seed, *extra)
        path = self.cache / f'{key}.npz'
        if not self.recall(path):
            with Stage(f'QOPS demonstrations ({which} targets)', self.launch) as st:
                self.control('qops')
                self.drv.set_parameters('/w0/qops', {
                    'target_set': which, 'learning_seed': self.e.learning_seed,
                    'record_seed': demo_seed, 'record_repeats': repeats,
                    'dataset_file': str(path)})
                if noise != sim_noise:
                    self.drv.set_parameters('/w0/arm_sim', {'noise_std': noise})
                try:
                    info = self.drv.trigger('/w0/qops/record_demonstrations', self.timeout,
                                            st.check, idempotent=False)
                finally:
                    if noise != sim_noise:
                        self.drv.set_parameters('/w0/arm_sim', {'noise_std': sim_noise})
                wall = info.get('wall_s', st.elapsed)
                self.remember(path, {f'qops_{which}_s': wall,
                                     f'qops_{which}_per_trajectory': wall / max(1, info.get('episodes', 1))})
        return path, demos.load(path)

    def train_xcsf(self, demo_path: Path, seed: int | None = None) -> Path:
        """XCSF trained on demo_path by /w0's ~/train, with train_seed `seed` (None: the
        config's); returns the population file."""
        x = self.cfg.node('xcsf_policy')
        own = int(x.get('train_seed', node_parameters('xcsf_policy')['train_seed'].default))
        seed = own if seed is None else int(seed)
        if seed != own:
            x['train_seed'] = seed          # the config's own seed keeps its cache key
        key = self.cfg.key('xcsf', x, demo_path.name)
        path = self.cache / f'{key}.npz'
        if not self.recall(path):
            with Stage(f'XCSF training (train_seed {seed})', self.launch) as st:
                self.drv.set_parameters('/w0/xcsf_policy', {'dataset_file': str(demo_path),
                                                           'population_file': str(path),
                                                           'train_seed': seed})
                progress, sub = self.drv.subscribe_json('/w0/xcsf_policy/progress')
                check = st.follow(progress, training_line)
                try:
                    self.drv.trigger('/w0/xcsf_policy/train', 60.0, st.check, idempotent=False)
                    self.drv.spin_until(lambda: progress and ('done' in progress[-1] or
                                                              'error' in progress[-1]),
                                        self.timeout, 'XCSF training', period=0.5, check=check)
                    check()     # the last message (done: kept seeds, support radius)
                finally:
                    self.drv.node.destroy_subscription(sub)
                if 'error' in progress[-1]:
                    raise DriverError(f"XCSF training failed: {progress[-1]['error']}")
                self.drv.trigger('/w0/xcsf_policy/save', 120.0, st.check)
                self.remember(path, {'xcsf_train': progress[-1].get('train_s', st.elapsed)})
        return path

    def evaluate(self, label: str, population: Path) -> dict:
        """The XCSF policy of `population` on the test targets through /w0's topics, on
        eval_repeats noise draws (episode id k n + j: draw k of target j; draw 0 has the
        ids 0..n-1 of a single evaluation). 'J', 'reached' (n,): draw 0; 'J_draws',
        'reached_draws' (K, n); 'traj': draw 0's recorded figure trajectories."""
        K, n = self.e.eval_repeats, len(self.test)
        key = self.cfg.key(f'eval_{label}', str(population.relative_to(self.cache)), self.e.eval_seed,
                           self.figure_ids(),
                           self.cfg.node('arm_sim').get('noise_std', 0.02), K)
        path = self.cache / f'{key}.npz'
        if not self.recall(path):
            with Stage(f'{label} policy on the test targets ({K} noise draws)', self.launch) as st:
                self.drv.set_parameters('/w0/xcsf_policy', {'population_file': str(population),
                                                           'use_generation': False})
                self.drv.trigger('/w0/xcsf_policy/load', 120.0, st.check)
                self.control('xcsf_policy')
                t0 = time.perf_counter()
                table, rec = self.drv.run_batch('/w0', np.tile(self.test.q, (K, 1)),
                                                self.e.eval_seed, record=self.figure_ids(),
                                                timeout=self.timeout, check=st.check)
                wall = time.perf_counter() - t0
                xy = {int(i): forward_kinematics(r[:, 4:6]) for i, r in rec.items()}
                np.savez(path, J=table[:, 1].reshape(K, n), reached=table[:, 2].reshape(K, n) > 0.5,
                         steps=table[:, 3].reshape(K, n), wall_s=wall,
                         traj_ids=np.array(sorted(xy)), **{f'traj_{i}': v for i, v in xy.items()})
                self.remember(path, {f'{label}_per_trajectory': wall / (K * n)})
        z = np.load(path)
        J, reached = z['J'], z['reached']                       # (K, n) each
        return {'J': J[0], 'reached': reached[0], 'J_draws': J, 'reached_draws': reached,
                'traj': {int(i): z[f'traj_{i}'] for i in z['traj_ids']}}

    def run_ceps(self, population: Path) -> SearchRun:
        """The ceps section's search from population through every worker (cached by its
        settings and the population's path in the cache); self.timings is left as it is."""
        c = {**ceps_defaults(), **self.cfg.node('ceps')}   # defaults too: they key the cache
        chosen = resolve_final(c['optimizer'], c['final'])
        search = {k: v for k, v in c.items()                    # neither changes a sample
                  if k not in ('final', 'record_winner')}
        out = self.cache / self.cfg.key('ceps', search, str(population.relative_to(self.cache)),
                                        self.e.workers)
        final = out / f'population_ceps_{chosen}.npz'    # one search, either policy: a
        summary_file = out / f'summary_{chosen}.json'      # finished one is read back
        if not self.recall(final, keep=False):
            with Stage(report.optimizer_name(c.get('optimizer', 'ceps')), self.launch) as st:
                self.control('xcsf_policy')
                for k in range(self.e.workers):   # every worker plays sample variants of pop
                    self.drv.set_parameters(f'/w{k}/xcsf_policy', {
                        'population_file': str(population), 'use_generation': True})
                    self.drv.trigger(f'/w{k}/xcsf_policy/load', 120.0, st.check)
                    self.drv.set_bool(f'/w{k}/xcsf_policy/active', True)
                self.drv.set_parameters('/ceps', {'population_file': str(population),
                                                  'output_dir': str(out)})
                remember_search(self.launch, self.e.workers, population, out, c)
                progress, sub = self.drv.subscribe_json('/ceps/progress')
                check = st.follow(progress, progress_line)
                plan = parse_kill(self.e.kill, self.e.workers, int(c.get('T', 40)))
                arm_in_node(self.drv, plan)
                self.drv.trigger('/ceps/start', 60.0, st.check, idempotent=False)
                watch = SearchWatch(self.drv, self.launch, progress, plan)
                self.launch.respawning = True
                try:
                    self.drv.spin_until(watch.done, self.timeout, 'CEPS to finish',
                                        period=0.2, check=check)
                finally:
                    self.launch.respawning = False
                    watch.close()
                    disarm_in_node(self.drv, plan)
                    self.drv.node.destroy_subscription(sub)
                if watch.status.get('state') != 'done':
                    raise DriverError(f"CEPS failed: {watch.status.get('error') or watch.status}")
                watch.write(out / 'faults.json', self.e.kill)
                (out / 'population_ceps.npz').replace(final)
                (out / 'summary.json').replace(summary_file)
                summary = json.loads(summary_file.read_text())
                sel = (summary.get('selection') or {}).get('seconds', 0.0)  # final 'select'
                self.remember(final, {'ceps_total': summary['seconds'] + sel
                                      if summary.get('seconds') is not None else st.elapsed,
                                      'ceps_total_estimated': summary.get('seconds_estimated',
                                                                          False)}, keep=False)
        summary = json.loads(summary_file.read_text())
        fl = out / 'faults.json'
        curve = summary.get('curve', {})
        return SearchRun(final, [{'best_J': b, 'mean_J': m} for b, m in zip(
            curve.get('best_J', []), curve.get('mean_J', []))],
            json.loads(final.with_suffix('.json').read_text()),
            json.loads(fl.read_text()) if fl.exists() else {}, summary.get('selection'))

    def learn_and_tune(self, demo_path: Path, seed: int | None,
                       tune: bool) -> tuple[dict, SearchRun | None, Path]:
        """The training-dependent stages for one XCSF training seed: train, evaluate and (if
        tune) search and evaluate the tuned policy. Returns (per_target rows 'xcsf' and
        'ceps' as evaluate() gives them, the search (None if not tune), the XCSF population
        file)."""
        pop = self.train_xcsf(demo_path, seed)
        per_target, search = {'xcsf': self.evaluate('xcsf', pop)}, None
        if tune:
            search = self.run_ceps(pop)
            per_target['ceps'] = self.evaluate('ceps', search.population)
        return per_target, search, pop

    def figure_ids(self) -> list[int]:
        """Test targets drawn in Fig. 5: a sub-grid spread over the 11 x 11 joint grid."""
        n = self.e.figure_targets
        if not n:
            return []
        side = int(np.ceil(np.sqrt(n)))
        g = np.linspace(1, 9, side).round().astype(int)
        return [int(i * 11 + j) for i in g for j in g][:n]


def progress_line(pr: dict) -> str | None:
    """The line an experiment prints for a /ceps/progress message (None: none)."""
    if 'iteration' in pr:
        return (f"iteration {pr['iteration']}/{pr['T']}: best J {pr['best_J']:.3f}, "
                f"mean J {pr['mean_J']:.3f}, {pr['episodes_per_s']:.0f} episodes/s")
    if 'selection' in pr:
        return (f"selection {pr['selection']}/{pr['of']}: iteration {pr['policy_iteration']}'s "
                f"policy, J {pr['J_select']:.3f} on the selection draws")
    return None


def run(cfg: Config, fresh: bool = False, results_dir: Path | None = None) -> Path:
    """Run every stage (cached ones are skipped); returns results/<name>/report.json."""
    out = (results_dir or workspace_root() / 'results') / cfg.experiment.name
    if fresh and (out / 'cache').exists():
        shutil.rmtree(out / 'cache')
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    seeds = training_seeds(cfg)
    with Launcher(out / 'logs', echo=True, respawn_limit=cfg.experiment.respawn_limit,
                  respawn_delay_s=cfg.experiment.respawn_delay_s) as launch, \
            SystemDriver('experiment') as drv:
        p = Pipeline(cfg, out, launch, drv)
        p.start_nodes()
        learn_path, learn_ds = p.demonstrations('learning')
        _, test_ds = p.demonstrations('test')
        qops = {'J': test_ds.J, 'reached': test_ds.reached}
        per_target, search, pop = p.learn_and_tune(learn_path, None, cfg.experiment.run_ceps)
        if search is not None:   # the report's search is the first training seed's
            p.timings.update(search.timings)
        per_target['qops'] = qops
        dagger_extra = {}
        if cfg.experiment.dagger_rounds:   # the correction stage (DAgger) and its baseline
            from .correction import correction_rows
            rows, dagger_extra = correction_rows(p, pop, learn_path)
            per_target.update(rows)
        runs = [seed_run(seeds[0], per_target, p.test, search.seconds if search else None)]
        main_timings = dict(p.timings)   # the report's are the first run's
        n_ceps = cfg.experiment.ceps_seeds or len(seeds)
        for i, seed in enumerate(seeds[1:], start=1):
            path_i = p.demonstrations('learning', cfg.experiment.demo_seed + i)[0] \
                if cfg.experiment.seeds_demos else learn_path
            tune = cfg.experiment.run_ceps and i < n_ceps
            res, search_i, _ = p.learn_and_tune(path_i, seed, tune)
            runs.append(seed_run(seed, {**res, 'qops': qops}, p.test,
                                 search_i.seconds if search_i else None))
        p.timings = main_timings
    ids = p.figure_ids()
    extra = {'over_seeds': report.over_seeds(runs)} if len(runs) > 1 else {}
    rep = report.build_report(
        config={'file': cfg.display_path, 'overrides': list(cfg.overrides),
                'experiment': cfg.experiment.__dict__, 'nodes': cfg.nodes},
        targets={'test_xy': p.test.xy, 'learning_xy': p.learning.xy},
        per_target=per_target,
        timings={'qops_plan_per_trajectory': p.timings.get('qops_test_per_trajectory'),
                 'xcsf_train': p.timings.get('xcsf_train'),
                 'xcsf_per_trajectory': p.timings.get('xcsf_per_trajectory'),
                 'ceps_total': p.timings.get('ceps_total')},
        reduced=reduced_indices(p.test).tolist(),
        extra={'trajectories': {
            'qops_learning': trajectories(learn_ds, range(len(learn_ds.J))),
            'qops_test': trajectories(test_ds, ids),
            **{f'{row}_test': policy_trajectories(per_target[row], p.test.xy, ids)
               for row in ('xcsf', 'ceps') if row in per_target}},
            'ceps_history': search.history if search else [],
            'faults': search.faults if search else {}, **extra,
            **({'ceps_selection': search.selection} if search and search.selection else {}),
            'provenance': {'machine': machine(), 'commit': commit()},
            'noise_averaged': runs[0]['noise_averaged'], **dagger_extra,
            'timings_extra_s': {**p.timings, **wall_timings(time.monotonic() - t_start, p.cached)}})
    path = report.write_report(rep, out)
    figures.draw_all(rep, out)
    print((out / 'table1.md').read_text())
    print(f"[experiment] wrote {path} and figures in {out}", flush=True)
    return path


def warm_numba() -> None:
    """Compile every kernel into numba's cache before any node starts (tools/warm_numba.py,
    where the workspace has it): a process that compiles a kernel itself computes ~1e-14
    differently from one that loads it, and the stages would depend on which did."""
    try:
        warm = workspace_root() / 'tools' / 'warm_numba.py'
    except FileNotFoundError:
        return
    if warm.exists():
        out = subprocess.run([sys.executable, str(warm)], capture_output=True, text=True)
        if out.returncode:
            raise DriverError(f"tools/warm_numba.py failed: {out.stderr[-2000:]}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--config', default='ros_ws/config/default.yaml', help='ROS parameter YAML')
    ap.add_argument('--name', default=None, help='results/<name>/ (default: experiment.name)')
    ap.add_argument('--set', action='append', default=[], metavar='SECTION.KEY=VALUE',
                    help='override one setting of the config (repeatable), e.g. '
                         '--set ceps.optimizer=sep_cma --set experiment.name=paper_sep_cma')
    ap.add_argument('--fresh', action='store_true', help='ignore cached stage outputs')
    ap.add_argument('--results-dir', type=Path, default=None, help='parent of <name>/ (default: results/)')
    args = ap.parse_args(argv)
    try:
        cfg = load_config(args.config, args.name, args.set)
        warm_numba()
        run(cfg, args.fresh, args.results_dir)
    except (ValueError, FileNotFoundError) as e:
        print(f"experiment: {e}", file=sys.stderr)
        return 2
    except (NodeDied, DriverError) as e:
        print(f"experiment failed: {e}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):   # Ctrl-C, or SIGINT mid-spin
        print("experiment interrupted: every node stopped; a rerun resumes from the cached "
              "stages and the search's checkpoint", file=sys.stderr)
        return 130
    return 0


if __name__ == '__main__':
    sys.exit(main())
