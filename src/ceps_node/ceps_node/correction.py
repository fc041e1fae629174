"""The correction stage of the experiment (DAgger, issue 19), through the node processes.

After the XCSF training, rounds r = 1..R (`experiment.dagger_*`, correction_params.py):
1. the round-(r-1) population is loaded into /w0/xcsf_policy, which plays one episode
   toward each of `dagger_targets` targets uniform over the joint box (seeded; never the
   test grid) on /w0/arm_sim (batch topics, every state recorded);
2. `dagger_states` of the visited states (spread evenly over the episodes, uniform over
   each episode's steps) are labelled by /w0/qops on ~/label/request (one message, the
   first action of a plan from each state: qops_node.labels);
3. the labelled pairs join the aggregate (labels_r.npz, schema qops_labels), and
   /w0/xcsf_policy ~/learn continues the same population on the demonstrations plus the
   aggregate for `dagger_iterations`; ~/save writes round_r.npz;
4. the new policy plays `dagger_val_targets` validation targets (uniform over the joint
   box, seeded): val_J. Each round's summary {round, states, labelled_total, plans, val_J,
   seconds} is published on /experiment/dagger (std_msgs/String JSON) and printed.
Every round is cached (cache/dagger-<key>/round_r.npz) by the settings it depends on,
except the number of rounds: more rounds continue from the last cached one.

The baseline `wide_demos`: QOPS demonstrations (~/record_demonstrations, target_set custom)
of the 100 learning targets plus as many targets uniform over the joint box (elbow up,
q2 > 0.01: qops's custom targets are Cartesian) as the correction made QOPS plans, trained by ~/train for the base training's iterations plus
R x dagger_iterations (the same learning as the corrected population).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from std_msgs.msg import Float64MultiArray, String

from arm_sim_node import batch_protocol as bp
from arm_sim_node.task import learning_targets
from qops_node import dataset as demos
from qops_node import labels as qlabels
from qops_node.labels import subsample
from xcsf_policy_node.run_selection import workspace_targets

from .driver import RELIABLE, DriverError, matched_all

ROUND_KEYS = ('round', 'states', 'labelled_total', 'plans', 'val_J', 'seconds')
PROGRESS_TOPIC = '/experiment/dagger'


def label_states(drv, ns: str, table: np.ndarray, timeout: float, check=None
                 ) -> tuple[np.ndarray, np.ndarray, dict]:
    """Label the rows (B, 8) (labels.REQUEST_FIELDS, unique episode ids) by the qops node of
    namespace ns: (result table (B, 9) in request order, trajectory rows (m, 14) of
    ~/label/trajectories (qops label_trajectory_stride > 0; else none), status of
    ~/label/status)."""
    ns = ns.rstrip('/')
    got: dict[int, np.ndarray] = {}
    status: list[dict] = []
    traj: list[np.ndarray] = []
    kt = len(qlabels.TRAJECTORY_FIELDS)

    def on_traj(msg):
        data = np.asarray(msg.data, dtype=np.float64)
        if data.size % kt == 0 and data.size:
            t = data.reshape(-1, kt)
            if first <= t[0, 0] <= last:
                traj.append(t.copy())
    first, last = int(table[0, 0]), int(table[-1, 0])

    def on_result(msg):
        k = len(qlabels.RESULT_FIELDS)   # NaN actions in refused rows: no finite check
        data = np.asarray(msg.data, dtype=np.float64)
        if data.size % k:
            return
        for row in data.reshape(-1, k):
            got[int(row[0])] = row.copy()

    def on_status(msg):
        d = json.loads(msg.data)
        if d.get('first') == first and d.get('last') == last or 'error' in d:
            status.append(d)

    pub = drv.node.create_publisher(Float64MultiArray, f"{ns}/qops/label/request", RELIABLE)
    subs = [drv.node.create_subscription(Float64MultiArray, f"{ns}/qops/label/result",
                                         on_result, RELIABLE),
            drv.node.create_subscription(String, f"{ns}/qops/label/status", on_status,
                                         RELIABLE),
            drv.node.create_subscription(Float64MultiArray, f"{ns}/qops/label/trajectories",
                                         on_traj, RELIABLE)]
    try:
        drv.spin_until(lambda: pub.get_subscription_count() > 0 and matched_all(
            drv.node, pub, f"{ns}/qops/label/request") and all(
            s.get_publisher_count() > 0 for s in subs[:2]), 30.0, f"{ns}/qops/label/request",
            check=check)
        drv.executor.spin_once(timeout_sec=0.2)
        pub.publish(bp.to_msg(Float64MultiArray, table))
        ids = table[:, 0].astype(np.int64)
        drv.spin_until(lambda: bool(status) and ('error' in status[-1] or (all(
            int(i) in got for i in ids) and sum(map(len, traj)) >= status[-1].get(
                'trajectory_rows', 0))), timeout, f"labels from {ns}/qops", period=0.2,
            check=check)
    finally:
        drv.node.destroy_publisher(pub)
        for s in subs:
            drv.node.destroy_subscription(s)
    if 'error' in status[-1]:
        raise DriverError(f"labelling refused: {status[-1]['error']}")
    return (np.stack([got[int(i)] for i in ids]),
            np.concatenate(traj) if traj else np.zeros((0, kt)), status[-1])


class Correction:
    """The correction stage of a Pipeline (experiment.Pipeline) and its wide_demos baseline."""

    def __init__(self, pipeline):
        self.p = pipeline
        self.e = pipeline.cfg.experiment
        self.pub = pipeline.drv.node.create_publisher(String, PROGRESS_TOPIC, RELIABLE)

    def _dir(self, pop: Path, demo_path: Path) -> Path:
        e = self.e
        d = self.p.cache / self.p.cfg.key(
            'dagger', self.p.cfg.node('xcsf_policy'), self.p.cfg.node('qops'),
            self.p.cfg.node('arm_sim').get('noise_std', 0.02), pop.name, demo_path.name,
            e.dagger_targets, e.dagger_states, e.dagger_budget, e.dagger_iterations,
            e.dagger_val_targets, e.dagger_seed)
        d.mkdir(parents=True, exist_ok=True)
        return d

    def val_J(self, check) -> float:
        """Mean J of the installed /w0 policy on the validation targets."""
        q = workspace_targets(self.e.dagger_val_targets, 10_000 + self.e.dagger_seed)
        self.p.control('xcsf_policy')
        table, _ = self.p.drv.run_batch('/w0', q, 20_000 + self.e.dagger_seed,
                                        timeout=self.p.timeout, check=check)
        return float(table[:, 1].mean())

    def load(self, population: Path, check) -> None:
        self.p.drv.set_parameters('/w0/xcsf_policy', {'population_file': str(population),
                                                     'use_generation': False})
        self.p.drv.trigger('/w0/xcsf_policy/load', 120.0, check)

    def run(self, pop: Path, demo_path: Path) -> tuple[Path, list[dict]]:
        """Rounds 1..R from population pop (trained on demo_path); (last population, the
        per-round summaries, round 0 = pop itself)."""
        from .experiment import Stage
        d, e = self._dir(pop, demo_path), self.e
        rounds, prev, used = [], pop, 0
        for r in range(0, e.dagger_rounds + 1):
            out = d / f'round_{r}.npz'
            info_file = d / f'round_{r}.info.json'
            if r > 0 and self.p.recall(out) and info_file.exists():
                info = json.loads(info_file.read_text())
            elif r == 0 and info_file.exists():
                info = json.loads(info_file.read_text())
            else:
                with Stage(f'correction round {r}/{e.dagger_rounds}', self.p.launch) as st:
                    info = self._round(r, prev, demo_path, d, used, st)
                    info_file.write_text(json.dumps(info))
                    if r > 0:
                        self.p.remember(out, {f'dagger_round_{r}_s': info['seconds']})
            rounds.append(info)
            used = info['plans']
            self.pub.publish(String(data=json.dumps(info)))
            print(f"[experiment]   correction round {r}: {info['states']} states labelled "
                  f"({info['labelled_total']} in all, {info['plans']} plans), val J "
                  f"{info['val_J']:.2f}, {info['seconds']:.0f} s", flush=True)
            prev = out if r > 0 else pop
        return prev, rounds

    def _round(self, r: int, prev: Path, demo_path: Path, d: Path, used: int, st) -> dict:
        e, drv, t0 = self.e, self.p.drv, time.monotonic()
        self.load(prev, st.check)
        if r == 0:
            return {'round': 0, 'states': 0, 'labelled_total': 0, 'plans': 0,
                    'val_J': self.val_J(st.check), 'seconds': round(time.monotonic() - t0, 1)}
        rng = np.random.default_rng([e.dagger_seed, r])
        q = workspace_targets(e.dagger_targets, 1000 * e.dagger_seed + r)
        ids = np.arange(e.dagger_targets) + 1_000_000 * r
        self.p.control('xcsf_policy')
        _, rec = drv.run_batch('/w0', q, 30_000 + 1000 * e.dagger_seed + r, episode_ids=ids,
                               record=ids, timeout=self.p.timeout, check=st.check)
        n = min(e.dagger_states, e.dagger_budget - used)
        states = subsample(rec, ids, n, rng) if n > 0 else np.zeros((0, 8))
        t_play = time.monotonic() - t0
        S, A = (qlabels.load_labels(d / f'labels_{r - 1}.npz') if r > 1 else
                (np.zeros((0, 6)), np.zeros((0, 6))))
        plans, refused = 0, 0
        if len(states):
            table = np.column_stack([np.arange(len(states)) + 1_000_000 * r, states[:, 1],
                                     states[:, 2:8]])
            res, traj, status = label_states(drv, '/w0', table, self.p.timeout, st.check)
            ok = res[:, 2] > 0.5
            if len(traj):   # the plans' steps from the states (their step 0: the labels)
                S, A = np.concatenate([S, traj[:, 2:8]]), np.concatenate([A, traj[:, 8:14]])
            else:
                S, A = np.concatenate([S, states[ok, 2:8]]), np.concatenate([A, res[ok, 3:9]])
            plans, refused = int(status['plans']), len(status['refused'])
        t_label = time.monotonic() - t0 - t_play
        labels_file = d / f'labels_{r}.npz'
        qlabels.save_labels(labels_file, S, A, {'round': r, 'demonstrations': demo_path.name})
        self._learn(demo_path, labels_file, r, d / f'round_{r}.npz', st)
        t_learn = time.monotonic() - t0 - t_play - t_label
        return {'round': r, 'states': len(states) - refused, 'refused': refused,
                'labelled_total': len(S), 'plans': used + plans,
                'val_J': self.val_J(st.check), 'play_s': round(t_play, 1),
                'label_s': round(t_label, 1), 'learn_s': round(t_learn, 1),
                'seconds': round(time.monotonic() - t0, 1)}

    def _learn(self, demo_path: Path, labels_file: Path, r: int, out: Path, st) -> None:
        drv = self.p.drv
        x = self.p.cfg.node('xcsf_policy')
        drv.set_parameters('/w0/xcsf_policy', {
            'dataset_file': str(demo_path), 'labels_file': str(labels_file),
            'learn_iterations': self.e.dagger_iterations,
            'learn_seed': int(x.get('train_seed', 0)) * 1000 + r})
        progress, sub = drv.subscribe_json('/w0/xcsf_policy/progress')
        try:
            drv.trigger('/w0/xcsf_policy/learn', 60.0, st.check, idempotent=False)
            drv.spin_until(lambda: progress and ('done' in progress[-1] or 'error' in progress[-1]),
                           self.p.timeout, 'XCSF learning', period=0.5, check=st.check)
        finally:
            drv.node.destroy_subscription(sub)
        if 'error' in progress[-1]:
            raise DriverError(f"XCSF learning failed: {progress[-1]['error']}")
        drv.set_parameters('/w0/xcsf_policy', {'population_file': str(out), 'labels_file': ''})
        drv.trigger('/w0/xcsf_policy/save', 120.0, st.check)

    def wide_demos(self, n_plans: int) -> Path:
        """Population of the wide_demos baseline (module docstring)."""
        from .experiment import Stage
        e, cfg, p = self.e, self.p.cfg, self.p
        x = cfg.node('xcsf_policy')
        iters = int(x.get('train_iterations', 100000)) + e.dagger_rounds * e.dagger_iterations
        key = cfg.key('demos_wide_elbow_up', cfg.node('qops'), cfg.node('arm_sim').get('noise_std', 0.02),
                      e.learning_seed, e.demo_seed, e.dagger_seed, n_plans, iters)
        path = p.cache / f'{key}.npz'
        if not p.recall(path):
            lt = learning_targets(e.learning_seed)
            from arm_sim_node.plant import forward_kinematics
            q = workspace_targets(4 * n_plans + 8, 40_000 + e.dagger_seed)
            q = q[q[:, 1] > 0.01][:n_plans]   # qops's custom targets: elbow-positive IK
            xy = np.concatenate([lt.xy, forward_kinematics(q)]) if n_plans else lt.xy
            with Stage(f'QOPS demonstrations (wide: {len(xy)} targets)', p.launch) as st:
                p.control('qops')
                p.drv.set_parameters('/w0/qops', {
                    'target_set': 'custom', 'targets_xy': [float(v) for v in xy.ravel()],
                    'record_seed': e.demo_seed, 'record_repeats': 1, 'dataset_file': str(path)})
                info = p.drv.trigger('/w0/qops/record_demonstrations', p.timeout, st.check,
                                     idempotent=False)
                p.remember(path, {'qops_wide_s': info.get('wall_s', st.elapsed)})
        if e.wide_learning_repeats > 1:
            path = self._weighted(path, learning_targets(e.learning_seed).xy)
        p.drv.set_parameters('/w0/xcsf_policy', {'train_iterations': iters})
        try:
            return p.train_xcsf(path)
        finally:
            p.drv.set_parameters('/w0/xcsf_policy', {
                'train_iterations': int(x.get('train_iterations', 100000))})


    def _weighted(self, path: Path, learning_xy: np.ndarray) -> Path:
        """The wide demonstrations with their first episodes, those of the learning targets
        learning_xy (n, 2), wide_learning_repeats times: a dataset file beside path."""
        k, n = self.e.wide_learning_repeats, len(learning_xy)
        out = path.with_name(f'{path.stem}-learning_x{k}.npz')
        if not out.exists():
            ds = demos.load(path)
            if not np.allclose(ds.target_xy[:n], learning_xy):
                raise ValueError(f"{path}: its first {n} episodes are not the learning targets'")
            keep = np.r_[np.tile(np.arange(n), k - 1), np.arange(ds.n_episodes)]
            demos.save(out, ds.take(keep))
        return out


def correction_rows(pipeline, pop: Path, demo_path: Path) -> tuple[dict, dict]:
    """Run the correction stage, its baseline and the searches from their policies
    (experiment.dagger_tune, wide_tune): (per_target rows 'dagger', 'dagger_tuned',
    'wide_demos', 'wide_tuned' (Pipeline.evaluate results), report extras {'dagger_rounds':
    [...], 'dagger_tune' and 'wide_tune': {seconds, history, faults, selection}})."""
    c, e = Correction(pipeline), pipeline.cfg.experiment
    final, rounds = c.run(pop, demo_path)
    rows = {'dagger': pipeline.evaluate('dagger', final)}
    extra: dict = {'dagger_rounds': rounds}

    def tuned(flag: str, row: str, start: Path) -> None:   # the ceps section's search
        search = pipeline.run_ceps(start)
        extra[flag] = {'seconds': search.seconds, 'history': search.history,
                       'faults': search.faults, 'selection': search.selection}
        pipeline.timings[f'{flag}_s'] = search.seconds
        rows[row] = pipeline.evaluate(row, search.population)
    if e.dagger_tune:
        tuned('dagger_tune', 'dagger_tuned', final)
    if e.wide_demos:
        wide = c.wide_demos(rounds[-1]['plans'])
        rows['wide_demos'] = pipeline.evaluate('wide_demos', wide)
        if e.wide_tune:
            tuned('wide_tune', 'wide_tuned', wide)
    return rows, extra
