"""In-process study for issue 20: how far can the surrogate gradient take each target on its
own, and how can the targets' own steps make one policy?

Modes (each from the same population, on the 121 test targets, T iterations):
- local: every target its own copy of the weights and its own line search (the gradient
  optimiser's line rule, one target at a time): no target's step costs another, the
  ceiling of any local criterion (not one policy);
- sum: each iteration the targets' winning steps summed into one policy, scaled by the best
  of SCALES by mean J on the same draw;
- fedavg: the same, each classifier's weights moved by the mean of the steps of the targets
  whose episodes touch it;
- first-order: one line generation an iteration along the distilled step, the distillation
  taken at mu's own states with every target's step fixed at step0 (no per-target line);
- distill: the optimiser itself, `step_rule: distill` (ceps_node.gradient_search), in process,
  a row for each of --w-close's closest-approach weights and --missed-weight's weights.
Every result is the policy's mean J on 10 fresh noise draws against the start's.

    python studies/gradient_local.py --population <results/paper's seed-0 XCSF cache file>
        [--iterations 8] [--mode local sum fedavg first-order distill] [--out DIR]
        [--w-close 0 1000 ...] [--missed-weight 1 0 ...]

No ROS: the cores the nodes wrap. Writes OUT/table.md and OUT/study.json.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from arm_sim_node.batch_protocol import request_keys
from ceps_node.optimizers import LINE_STEPS, CEPSConfig, iteration_seeds
from ceps_node.policies import XCSFVariantPolicy, load_population
from ceps_node.provenance import machine
from ceps_node.search import InProcessEvaluator, run_search, target_set, trial_targets
from xcsf_policy_node.distill import distill
from xcsf_policy_node.episode_records import EpisodeRecorder, Recorded
from xcsf_policy_node.policy_gradient import episode_gradients

from study_output import write_table

NOISE_STD = 0.02
EVAL_SEEDS = tuple(range(1000, 1010))
SCALES = (0.5, 1.0, 2.0)
"""Factors tried on the combined step (sum, fedavg, first-order: with 0)."""
MODES = ('local', 'sum', 'fedavg', 'first-order', 'distill')


class _PerEpisode:
    """A generation shim: episode id e plays row e of the thetas (M = 1)."""

    trial_dirs = None

    def __init__(self, n: int):
        self.N, self.M = n, 1

    def variant_of(self, ids: np.ndarray) -> np.ndarray:
        return np.asarray(ids, np.int64)


def _rows(trial: np.ndarray, q: np.ndarray, seed: int) -> np.ndarray:
    E = len(trial)
    return np.column_stack([np.arange(E), np.full(E, float(seed)), q[trial], trial])


def play(ev, thetas, trial, q, seed, recorder=None) -> np.ndarray:
    """Result rows (E, 5) of episode e with weights thetas[e] toward q[trial[e]] on draw
    seed, trial j's noise common to all its episodes."""
    return ev.play(_rows(trial, q, seed), _PerEpisode(len(thetas)), thetas, recorder=recorder)


def directions(model, thetas, rec, ids, trial, q, seed, leak, w_dist) -> np.ndarray:
    """Normalised surrogate gradient (E, D) of the recorded episodes ids (E,) (thetas[k]
    played episode ids[k])."""
    allr = rec.take(np.asarray(ids), request_keys(_rows(trial, q, seed)), NOISE_STD)
    out = np.zeros_like(thetas)
    for k in range(len(ids)):
        a, b = allr.off[k], allr.off[k + 1]
        one = Recorded(allr.states[a:b], np.array([0, b - a]), allr.final_x[k:k + 1],
                       allr.keys[k:k + 1])
        out[k] = episode_gradients(model, thetas[k], one, noise_std=NOISE_STD, w_dist=w_dist,
                                   leak=leak).total(model.pop.size)
    n = np.linalg.norm(out, axis=1)
    return out / np.where(n > 0, n, 1.0)[:, None], allr


def sparse(d: np.ndarray, size: int) -> tuple:
    """Dense per-trial directions (M, D) as distill's (off, blocks, values)."""
    blocks = d.reshape(len(d), size, -1)
    nz = np.abs(blocks).sum(axis=2) > 0
    off = np.r_[0, np.cumsum(nz.sum(axis=1))]
    return off, np.concatenate([np.flatnonzero(r) for r in nz]), blocks[nz]


def per_target(model, theta0, q, ev, mode, T, leak, w_dist, step0, log):
    """local, sum, fedavg: each target's own line search from the shared (or its own) mu."""
    M, D, size = len(q), len(theta0), model.pop.size
    steps = np.r_[0.0, LINE_STEPS]
    mu = np.repeat(theta0[None], M, 0)
    s, d = np.full(M, step0), np.zeros((M, D))
    for it in range(T):
        _, noise = iteration_seeds(0, it, 1)
        K = len(steps) if it else 1
        thetas = np.concatenate([mu + a * s[:, None] * d for a in steps[:K]])
        trial = np.tile(np.arange(M), K)
        rec = EpisodeRecorder()
        res = play(ev, thetas, trial, q, noise, recorder=rec)
        J = res[:, 1].reshape(K, M)
        best = np.argmax(J, axis=0)
        ids = best * M + np.arange(M)
        if mode == 'local':
            mu, note = thetas[ids], f"J {J[best, np.arange(M)].mean():.2f}"
        else:
            delta = thetas[ids] - mu
            if mode == 'fedavg':
                touch = np.abs(d.reshape(M, size, -1)).sum(axis=2) > 0
                cnt = np.maximum(touch.sum(axis=0), 1)
                delta = (delta.reshape(M, size, -1).sum(axis=0) / cnt[:, None]).ravel()
            else:
                delta = delta.sum(axis=0)
            cand = np.stack([mu[0] + c * delta for c in SCALES])
            Jc = play(ev, np.repeat(cand, M, 0), np.tile(np.arange(M), len(SCALES)), q,
                      noise)[:, 1].reshape(len(SCALES), M).mean(axis=1)
            if Jc.max() > J[0].mean():
                mu = np.repeat(cand[int(np.argmax(Jc))][None], M, 0)
            note = f"mu {J[0].mean():.2f}, scales {np.round(Jc, 2).tolist()}"
        if it:
            s = np.where(best > 0, steps[best] * s * np.where(best == K - 1, 2.0, 1.0), s / 4)
        rec2 = rec if mode == 'local' else EpisodeRecorder()
        if mode != 'local':
            ids = np.arange(M)
            play(ev, mu, ids, q, noise, recorder=rec2)
        d, _ = directions(model, mu, rec2, ids, np.arange(M), q, noise, leak, w_dist)
        log(f"[study] {mode} it {it}: {note}")
    return mu[0] if mode != 'local' else mu


def first_order(model, theta0, q, ev, T, leak, w_dist, step0, log):
    M = len(q)
    mu, Delta = theta0.copy(), np.zeros_like(theta0)
    for it in range(T):
        _, noise = iteration_seeds(0, it, 1)
        cs = np.r_[0.0, SCALES] if it else np.zeros(1)
        rec = EpisodeRecorder()
        res = play(ev, np.repeat(np.stack([mu + c * Delta for c in cs]), M, 0),
                   np.tile(np.arange(M), len(cs)), q, noise, recorder=rec)
        J = res[:, 1].reshape(len(cs), M).mean(axis=1)
        k = int(np.argmax(J))
        mu = mu + cs[k] * Delta
        d, allr = directions(model, np.repeat(mu[None], M, 0), rec, k * M + np.arange(M),
                             np.arange(M), q, noise, leak, w_dist)
        trial = np.repeat(np.arange(M), np.diff(allr.off))
        Delta, _ = distill(model, allr.states, trial, sparse(d, model.pop.size),
                           np.full(M, step0))
        log(f"[study] first-order it {it}: line J {np.round(J, 2).tolist()} -> c {cs[k]:g}")
    return mu


def by_optimizer(model, theta0, q, ev, T, leak, w_dist, step0, log, w_close=0.0,
                 missed_weight=1.0):
    cfg = CEPSConfig(optimizer='gradient', step_rule='distill', T=T, M=len(q), H=ev.horizon,
                     noise_std=NOISE_STD, leak=leak, w_dist=w_dist, step0=step0,
                     w_close=w_close, missed_weight=missed_weight)
    opt = run_search(cfg, theta0, ev, model=model, on_progress=lambda p: log(
        f"[study] distill it {p['iteration'] - 1}: best J {p['best_J']:.2f}, scale "
        f"{p.get('scale')}, {p.get('trials_moved')} trials moved"))
    return opt.best_theta


def evaluate(ev, theta, q) -> tuple[float, float]:
    """Mean J and reached fraction over EVAL_SEEDS: theta (D,) or per target (M, D)."""
    M = len(q)
    thetas = np.repeat(theta[None], M, 0) if theta.ndim == 1 else theta
    r = np.concatenate([play(ev, thetas, np.arange(M), q, s) for s in EVAL_SEEDS])
    return float(r[:, 1].mean()), float(r[:, 2].mean())


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--population', required=True)
    ap.add_argument('--iterations', type=int, default=8)
    ap.add_argument('--mode', nargs='+', default=list(MODES), choices=MODES)
    ap.add_argument('--leak', type=float, default=0.1)
    ap.add_argument('--w-dist', type=float, default=1.0)
    ap.add_argument('--step0', type=float, default=0.1)
    ap.add_argument('--w-close', type=float, nargs='+', default=[0.0],
                    help='distill: the surrogate\'s closest-approach weights [J per m], a '
                         'row each')
    ap.add_argument('--missed-weight', type=float, nargs='+', default=[1.0],
                    help='distill: weights of the misses whose line kept mu (0: left out), a '
                         'row each')
    ap.add_argument('--out', default='results/paper_gradient/local_study')
    a = ap.parse_args(argv)
    if a.iterations < 1 or not 0 <= a.leak <= 1 or a.step0 <= 0 or a.w_dist < 0 \
            or min(a.w_close) < 0 or min(a.missed_weight) < 0:
        ap.error("need iterations >= 1, 0 <= leak <= 1, step0 > 0, w_dist >= 0, w_close >= 0, "
                 "missed_weight >= 0")
    knobs = {k: v for k, v, default in (('w_close', a.w_close, [0.0]),
                                        ('missed_weight', a.missed_weight, [1.0]))
             if v != default}                 # the distill settings varied, a row each
    if knobs and a.mode != ['distill']:
        ap.error("--w-close and --missed-weight apply to the distill mode only")
    model, theta0 = load_population(a.population)
    q = trial_targets(121, target_set('test'))
    ev = InProcessEvaluator(XCSFVariantPolicy(model), q, noise_std=NOISE_STD)
    log = lambda m: print(m, flush=True)
    t_all = time.perf_counter()
    J0, R0 = evaluate(ev, theta0, q)
    log(f"[study] theta0: J {J0:.2f}, reached {R0:.2f} ({len(EVAL_SEEDS)} fresh draws)")
    rows = []
    settings = [{'w_close': w, 'missed_weight': m} for w in a.w_close for m in a.missed_weight]
    runs = [(m, c) for m in a.mode for c in (settings if m == 'distill' else [{}])]
    for mode, c in runs:
        t0 = time.perf_counter()
        args = (model, theta0, q, ev)
        kw = dict(leak=a.leak, w_dist=a.w_dist, step0=a.step0, log=log)
        if mode == 'first-order':
            theta = first_order(*args, a.iterations, **kw)
        elif mode == 'distill':
            theta = by_optimizer(*args, a.iterations, **kw, **c)
        else:
            theta = per_target(*args, mode, a.iterations, **kw)
        J, R = evaluate(ev, theta, q)
        varied = {k: v for k, v in c.items() if k in knobs}
        rows.append({'mode': mode, 'J': J, 'dJ': J - J0, 'reached': R,
                     'seconds': time.perf_counter() - t0, **varied})
        log(f"[study] {mode}{''.join(f' {k} {v:g}' for k, v in varied.items())}: J {J:.2f} "
            f"(dJ {J - J0:+.2f}), reached {R:.2f}")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    mc = machine()
    (out / 'study.json').write_text(json.dumps({'machine': mc,
        'population': Path(a.population).name, 'iterations': a.iterations, 'leak': a.leak,
        'w_dist': a.w_dist, 'step0': a.step0, 'eval_seeds': EVAL_SEEDS,
        'theta0': {'J': J0, 'reached': R0}, 'rows': rows,
        'seconds': time.perf_counter() - t_all}, indent=1))
    what = {'local': 'each target its own weights (not one policy: the ceiling)',
            'sum': 'the targets\' steps summed', 'fedavg': 'each classifier: the mean of the '
            'steps of the targets touching it', 'first-order': 'distilled at mu\'s states, '
            'every step step0', 'distill': 'the optimiser, `step_rule: distill`'}
    lines = [f"# Each target's own gradient step, and one policy from them "
             f"({Path(a.population).name}, {model.pop.size} classifiers)", '',
             f"{a.iterations} iterations from theta0 (J {J0:.2f}, reached {R0:.2f}); J on "
             f"{len(EVAL_SEEDS)} fresh noise draws of the 121 test targets; leak {a.leak:g}, "
             f"w_dist {a.w_dist:g}, step0 {a.step0:g}.", '',
             '| mode | what | J | dJ | reached | s |', '|---|---|---|---|---|---|']
    label = lambda r: what[r['mode']] + ''.join(f", {k} {r[k]:g}" for k in knobs if k in r)
    lines += [f"| {r['mode']} | {label(r)} | {r['J']:.2f} | {r['dJ']:+.2f} | "
              f"{r['reached']:.2f} | {r['seconds']:.0f} |" for r in rows]
    tuning = ''.join(f" --{k.replace('_', '-')} {' '.join(f'{w:g}' for w in v)}"
                     for k, v in knobs.items())
    path = write_table(out, lines, f"python studies/gradient_local.py --population "
                       f"{Path(a.population).name} --iterations {a.iterations} --mode "
                       f"{' '.join(a.mode)}{tuning} --out {a.out}",
                       time.perf_counter() - t_all, mc)
    log(f"[study] wrote {path}")


if __name__ == '__main__':
    main()
