"""The search loop, its checkpoints and the in-process evaluator (ROS-free).

An evaluator is `evaluate(gen: Generation, noise_seed: int) -> J (N,)`: it plays the
N x M episodes of a generation (episode id e = i M + j: sample i, trial j) and returns
J_i = mean_j J_{i,j}; `evaluate.results(gen, noise_seed)` gives the episodes' result rows
(N M, 5) instead (an optimiser with `per_trial` is told those), `evaluate.gradient` a
gradient generation's rows and gradients. Every episode's noise key is noise.episode_keys(noise_seed, n_e)
with noise id n_e = e, or n_e = j with common noise (every sample of an iteration meets
the same noise on trial j: common random numbers, so samples are compared on equal
terms), so the result does not depend on how the episodes are split across batches or
workers.
`InProcessEvaluator` plays them with ArmBatch in this process; the ceps node's
distributed evaluator sends the same request table to worker processes.
"""
from __future__ import annotations

import json
import os
import tempfile
import zipfile
import time
from pathlib import Path
from typing import Callable

import numpy as np
from arm_sim_node.episodes import ArmBatch
from arm_sim_node.generation import Generation
from arm_sim_node.batch_protocol import request_keys
from arm_sim_node.task import learning_targets, test_targets

from .optimizers import CEPS, CEPSConfig, SepCMA, make_optimizer
from .selection import select_policy

Evaluator = Callable[[Generation, int], np.ndarray]
VariantPolicy = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""policy(states (A, 6) = (q*, q, qdot), variants (A,) int, thetas (K, D)) -> activations (A, 6)."""

CHECKPOINT_VERSION = 1


def trial_targets(M: int, q_targets: np.ndarray) -> np.ndarray:
    """Joint targets of the M trials (M, 2): trial j aims at target (j n) // M of the n given.

    M = n plays each target once (the paper: M = 121 test targets); M = 2n twice each;
    M < n a spread-out subset."""
    q = np.asarray(q_targets, dtype=np.float64).reshape(-1, 2)
    return q[(np.arange(M) * len(q)) // M]


def target_set(name: str) -> np.ndarray:
    """Joint targets (n, 2) of a named set: 'test' (121 grid) or 'learning' (100)."""
    if name == 'test':
        return test_targets().q
    if name == 'learning':
        return learning_targets().q
    raise ValueError(f"unknown target set {name!r}; expected 'test' or 'learning'")


def request_table(gen: Generation, q_trials: np.ndarray, noise_seed: int,
                  common_noise: bool = False) -> np.ndarray:
    """Batch request rows (N M, 5) = (episode id, noise seed, q*1, q*2, noise id), id
    e = i M + j; noise id e, or j with common_noise (always for a line generation)."""
    common_noise = common_noise or gen.steps is not None
    N, M = gen.N, gen.M
    q = np.asarray(q_trials, dtype=np.float64).reshape(M, 2)
    e = np.arange(N * M)
    return np.column_stack([e, np.full(N * M, float(noise_seed)), q[e % M],
                            e % M if common_noise else e])


def by_trial(rows: np.ndarray, M: int) -> np.ndarray:
    """Request rows (E, k) reordered by trial j = e mod M (stable: every variant of a target
    together, the targets in grid order), the order the distributed evaluator splits into
    shares: a worker gets whole targets of one region of the grid. A policy's cost per step
    grows with the targets in its batch (its match test screens each target's states in
    chunks, xcsf_policy_node.sliced_match), and nearby targets use the same classifiers."""
    return rows[np.argsort(rows[:, 0].astype(np.int64) % M, kind='stable')]


def sample_means(ids: np.ndarray, J: np.ndarray, N: int, M: int) -> np.ndarray:
    """J_i = mean over the M trials of sample i, from result rows (ids (E,), J (E,)) -> (N,).

    Raises ValueError unless every episode 0..N M-1 appears exactly once."""
    ids = np.asarray(ids, dtype=np.int64)
    if ids.size != N * M or not np.array_equal(np.sort(ids), np.arange(N * M)):
        raise ValueError(f"results must cover episodes 0..{N * M - 1} exactly once")
    order = np.argsort(ids)  # sum in episode order: the result is bit-identical however
    return np.bincount(ids[order] // M, weights=np.asarray(J)[order], minlength=N) / M  # split


class InProcessEvaluator:
    """Plays a generation's N M episodes in this process: ArmBatch + a variant policy.

    `timings` accumulates seconds spent in the plant ('simulation') and in the policy
    ('policy'), and counts plant steps ('steps'), for the benchmark."""

    def __init__(self, policy: VariantPolicy, q_trials: np.ndarray, *, horizon: int = 1000,
                 noise_std: float = 0.02, max_batch: int | None = None,
                 common_noise: bool = False):
        self.policy, self.q_trials = policy, np.asarray(q_trials, dtype=np.float64)
        self.common_noise = bool(common_noise)
        self.horizon, self.noise_std, self.max_batch = int(horizon), float(noise_std), max_batch
        self.timings = {'simulation': 0.0, 'policy': 0.0, 'steps': 0}
        self.kept = None   # a recorded generation's episodes (episode_records.KeptGeneration)

    def play(self, rows: np.ndarray, gen: Generation, thetas: np.ndarray | None = None,
             recorder=None) -> np.ndarray:
        """Play request rows (E, 4 or 5); returns result rows (E, 5) = (id, J, reached,
        steps, dist). recorder (policy_gradient.EpisodeRecorder) gets every answered row."""
        ids = rows[:, 0].astype(np.int64)
        variants, scale = gen.variant_of(ids), None
        if gen.trial_dirs is not None:   # mu + steps_v dir_j: row 0 mu, row 1 + j dir_j
            thetas = np.stack([gen.mu] + [gen.trial_direction(j) for j in range(gen.M)])
            variants, scale = 1 + ids % gen.M, gen.steps[variants]
        elif thetas is None:
            thetas = gen.thetas(np.arange(gen.N))
        env = ArmBatch(noise_std=self.noise_std, horizon=self.horizon)
        s = env.reset(rows[:, 2:4], request_keys(rows))
        tm = self.timings
        while not env.done:
            t0 = time.perf_counter()
            a = env.active
            u = self.policy(s, variants[a], thetas) if scale is None else \
                self.policy(s, variants[a], thetas, scale[a])
            if recorder is not None:
                recorder.add(ids[a], np.full(len(s), env.t), s, u)
            t1 = time.perf_counter()
            tm['steps'] += len(env.active)
            env.step(u)
            s = env.states()
            tm['policy'] += t1 - t0
            tm['simulation'] += time.perf_counter() - t1
        r = env.results()
        return np.column_stack([ids, r.J, r.reached, r.steps, r.final_distance])

    def results(self, gen: Generation, noise_seed: int,
                q_trials: np.ndarray | None = None) -> np.ndarray:
        """Result rows (N M, 5) = (id, J, reached, steps, dist) of the generation's
        episodes, in episode id order; q_trials (gen.M, 2): other trials than the search's."""
        rows = request_table(gen, self.q_trials if q_trials is None else q_trials,
                             noise_seed, self.common_noise)
        thetas = gen.thetas(np.arange(gen.N))
        step = self.max_batch or len(rows)
        kept = None
        if gen.record:   # kept for the recorded generation after it (the policy node's way)
            from xcsf_policy_node.episode_records import KeptGeneration
            kept = KeptGeneration()
            kept.start(gen.iteration, gen.M)
            kept.add_requests(rows)
        res = np.concatenate([self.play(rows[a:a + step], gen, thetas,
                                        recorder=None if kept is None else kept.recorder)
                              for a in range(0, len(rows), step)])
        if kept is not None:
            kept.add_results(res)
        self.kept = kept
        return res

    def __call__(self, gen: Generation, noise_seed: int) -> np.ndarray:
        res = self.results(gen, noise_seed)
        return sample_means(res[:, 0], res[:, 1], gen.N, gen.M)

    def gradient(self, gen: Generation, noise_seed: int) -> tuple:
        """(results (N M, 5) in episode order, their EpisodeGradients) of a gradient
        generation; the policy must be an XCSFVariantPolicy."""
        from xcsf_policy_node.policy_gradient import (EpisodeRecorder, generation_gradients,
                                                      kept_gradients)
        if gen.recorded >= 0 and self.kept is not None:   # the winner's kept episodes
            res, grads = kept_gradients(self.policy.model, gen, self.kept)
            self.kept = None
            if len(res) == gen.M:
                return res, grads
        rows = request_table(gen, self.q_trials, noise_seed, self.common_noise)
        rec = EpisodeRecorder()
        res = self.play(rows, gen, None, recorder=rec)
        grads = generation_gradients(self.policy.model, gen, rec, rows[:, 0], request_keys(rows))
        return res, grads


# -- checkpoints: one .npz (no pickle), written atomically after every iteration
def save_checkpoint(path: str | os.PathLike, opt: CEPS | SepCMA) -> None:
    """Write opt.state_dict() to path atomically (temporary file + os.replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + '.', suffix='.tmp.npz', dir=path.parent)
    try:
        with os.fdopen(fd, 'wb') as f:
            np.savez(f, checkpoint_version=np.array(CHECKPOINT_VERSION), **opt.state_dict())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_checkpoint(path: str | os.PathLike, cfg: CEPSConfig, theta0: np.ndarray,
                    model=None) -> CEPS | SepCMA:
    """The optimiser of cfg/theta0 restored from a checkpoint; ValueError if it does not fit."""
    try:
        with np.load(path, allow_pickle=False) as z:
            state = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(f"cannot read checkpoint {path}: {e}") from e
    if int(state.get('checkpoint_version', -1)) != CHECKPOINT_VERSION:
        raise ValueError(f"{path}: not a CEPS checkpoint of version {CHECKPOINT_VERSION}")
    opt = make_optimizer(cfg, theta0, model)
    try:
        opt.load_state(state)
    except KeyError as e:
        raise ValueError(f"{path}: checkpoint lacks {e}") from e
    return opt


def check_checkpoint(path: str | os.PathLike, cfg: CEPSConfig, theta0: np.ndarray) -> None:
    """ValueError unless the checkpoint at path can resume a run of cfg from theta0
    (readable, same optimiser, configuration and start policy); cheap (no replay)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            kind, conf, th0 = str(z['kind']), str(z['config']), z['theta0']
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as e:
        raise ValueError(f"cannot read checkpoint {path}: {e}") from e
    if kind != cfg.optimizer or not CEPSConfig.from_json(conf).same_search(cfg):
        raise ValueError(f"checkpoint {path} is of another configuration ({conf}); "
                         "delete it, name another, or set resume:=false")
    if not np.array_equal(th0, np.asarray(theta0, dtype=np.float64).ravel()):
        raise ValueError(f"checkpoint {path} started from another population")


class Cancelled(Exception):
    """Raised by an evaluator (or the loop) when a run is asked to stop."""


def run_search(cfg: CEPSConfig, theta0: np.ndarray, evaluate: Evaluator, *,
               checkpoint: str | os.PathLike | None = None, resume: bool = True,
               on_progress: Callable[[dict], None] | None = None,
               should_stop: Callable[[], bool] | None = None,
               max_iterations: int | None = None, model=None,
               on_select: Callable[[dict], None] | None = None) -> CEPS | SepCMA:
    """Run (or resume from `checkpoint`) a search to the end; checkpoint after every iteration.

    max_iterations stops early after that many iterations of this call (to simulate an
    interruption); should_stop() is polled between iterations (raises Cancelled); model:
    the XCSF population of theta0 (the gradient optimiser's distill rule needs it). A
    finished search with `final: select` then plays its candidates (selection.select_policy;
    on_select gets each one's result)."""
    if checkpoint is not None and resume and Path(checkpoint).exists():
        opt = load_checkpoint(checkpoint, cfg, theta0, model)
    else:
        opt = make_optimizer(cfg, theta0, model)
    done = 0
    while not opt.stop() and (max_iterations is None or done < max_iterations):
        if should_stop is not None and should_stop():
            raise Cancelled(f"stopped before iteration {opt.iteration}")
        t0, it, e0 = time.perf_counter(), opt.iteration, opt.episodes
        while opt.iteration == it:   # the distill rule plays three generations an iteration
            gen = opt.ask()
            if gen.gradient:
                opt.tell_gradient(*evaluate.gradient(gen, opt.noise_seed))
            elif opt.per_trial:
                opt.tell_results(evaluate.results(gen, opt.noise_seed))
            else:
                opt.tell(evaluate(gen, opt.noise_seed))
        opt.iteration_s = np.append(opt.iteration_s, time.perf_counter() - t0)
        if checkpoint is not None:
            save_checkpoint(checkpoint, opt)
        done += 1
        dt = opt.iteration_s[-1]
        if on_progress is not None:
            on_progress({**opt.progress(), 'seconds': dt,
                         'episodes_per_s': (opt.episodes - e0) / dt if dt > 0 else None})
    if opt.stop() and opt.cfg.final == 'select':
        select_policy(opt, evaluate, on_select, should_stop)
    return opt


def summary(opt: CEPS | SepCMA, **extra) -> dict:
    """JSON-able summary of a search: config, best J so far, per-iteration curves (mean and
    max J of the samples, J of the mean mu_t, best so far) and iteration times [s]."""
    h = opt.history_J
    best = np.maximum.accumulate(h.max(axis=1)) if len(h) else np.zeros(0)
    return {'config': json.loads(opt.cfg.to_json()), 'optimizer': opt.kind,
            'final': opt.cfg.final, 'iterations': opt.iteration, 'D': opt.dim,
            'best_J': float(opt.best_J) if np.isfinite(opt.best_J) else None,
            'best_iteration': opt.best_iteration, 'stalled': bool(opt.stalled),
            'curve': {'mean_J': h.mean(axis=1).tolist(), 'max_J': h.max(axis=1).tolist()
                      if len(h) else [], 'mu_J': [None if not np.isfinite(v) else float(v)
                                                  for v in opt.history_mean_J],
                      'best_J': np.maximum(best, np.fmax.accumulate(np.nan_to_num(
                          opt.history_mean_J, nan=-np.inf))).tolist() if len(h) else []},
            'episodes': opt.episodes, 'selection': opt.selection,
            'iteration_s': [None if np.isnan(v) else float(v) for v in opt.iteration_s],
            **search_seconds(opt.iteration_s, opt.cfg.T), **extra}


def search_seconds(iteration_s: np.ndarray, T: int) -> dict:
    """'seconds': wall time of the search, the sum of its iteration times (over resumes);
    where some iterations are untimed (older checkpoint), their mean times T instead, with
    'seconds_estimated': True."""
    t = np.asarray(iteration_s, dtype=np.float64)
    timed = t[~np.isnan(t)]
    if timed.size == t.size:
        return {'seconds': float(timed.sum()), 'seconds_estimated': False}
    return {'seconds': float(timed.mean() * T) if timed.size else None,
            'seconds_estimated': True}
