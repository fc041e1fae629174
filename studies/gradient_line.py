"""In-process study of the gradient optimiser's direction (issue 20): on one XCSF population
and one noise draw of the 121 test targets, J along theta0 + a d for step norms a, d the
normalised surrogate gradient, exact (leak 0) or straight-through through the clip at u = 0
and u = 1 (leak > 0, xcsf_policy_node.policy_gradient), on the draw the gradient was taken
on and on a fresh draw.

    python studies/gradient_line.py --population results/paper/cache/xcsf-041c1f4c830c.npz
        [--steps 0.01 0.03 0.1 0.3 1] [--leak 0 0.1 1] [--w-dist 1] [--out DIR]

The population is results/paper's seed-0 XCSF population (its cache file, made by
`make experiment CONFIG=ros_ws/config/paper.yaml`). No ROS: the cores the nodes wrap
(arm_sim_node.batch_env, xcsf_policy_node.policy_gradient, ceps_node.search). Writes
OUT/table.md and OUT/study.json.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from arm_sim_node.batch_protocol import request_keys
from arm_sim_node.generation import Generation
from ceps_node.policies import XCSFVariantPolicy, load_population
from ceps_node.search import InProcessEvaluator, request_table, target_set, trial_targets
from xcsf_policy_node.episode_records import EpisodeRecorder
from xcsf_policy_node.policy_gradient import episode_gradients

NOISE_STD = 0.02
DRAWS = (11, 12)
"""Noise seeds: the gradient's own draw, and a fresh one."""


def play_line(ev: InProcessEvaluator, theta0: np.ndarray, d: np.ndarray, steps, M: int,
              seed: int) -> np.ndarray:
    """J (S + 1, M) of theta0 + a d for a in (0, *steps), on noise draw seed (common)."""
    gen = Generation(0, M, np.zeros(len(steps) + 1, np.int64), theta0, d,
                     steps=np.r_[0.0, steps])
    rows = request_table(gen, ev.q_trials, seed)
    res = ev.play(rows, gen)
    return res[:, 1].reshape(gen.N, M), res[:, 2].reshape(gen.N, M) > 0.5


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--population', required=True)
    ap.add_argument('--steps', type=float, nargs='+', default=[0.01, 0.03, 0.1, 0.3, 1.0])
    ap.add_argument('--leak', type=float, nargs='+', default=[0.0, 0.1, 1.0])
    ap.add_argument('--w-dist', type=float, default=1.0)
    ap.add_argument('--horizon', type=int, default=1000)
    ap.add_argument('--out', default='results/paper_gradient/line_study')
    a = ap.parse_args(argv)
    if any(s <= 0 for s in a.steps) or any(v < 0 for v in a.leak):
        ap.error("steps must be > 0 and leaks >= 0")
    model, theta0 = load_population(a.population)
    q = trial_targets(121, target_set('test'))
    M = len(q)
    ev = InProcessEvaluator(XCSFVariantPolicy(model), q, horizon=a.horizon,
                            noise_std=NOISE_STD, common_noise=True)
    t0 = time.perf_counter()
    gen = Generation(0, M, np.array([-1]), theta0, np.zeros(1), gradient=True,
                     w_dist=a.w_dist, noise_std=NOISE_STD)
    rows = request_table(gen, q, DRAWS[0])
    rec = EpisodeRecorder()
    ev.play(rows, gen, recorder=rec)
    played = rec.take(rows[:, 0].astype(np.int64), request_keys(rows), NOISE_STD)
    u = ev.policy(played.states, np.zeros(len(played.states), np.int64), theta0[None])
    clipped = float(np.mean((u <= 0) | (u >= 1)))
    print(f"[study] {model.pop.size} classifiers, {len(played.states)} states; "
          f"{100 * clipped:.1f}% of outputs clipped", flush=True)
    size = model.pop.size
    rows_out = []
    for leak in a.leak:
        g = episode_gradients(model, theta0, played, noise_std=NOISE_STD, w_dist=a.w_dist,
                              leak=leak)
        d = g.total(size).ravel()
        norm = float(np.linalg.norm(d))
        d = d / norm if norm > 0 else d
        same, same_r = play_line(ev, theta0, d, a.steps, M, DRAWS[0])
        fresh, fresh_r = play_line(ev, theta0, d, a.steps, M, DRAWS[1])
        for k, step in enumerate(a.steps, start=1):
            rows_out.append({
                'leak': leak, 'step': step, 'grad_norm': norm,
                'dJ_same': float(same[k].mean() - same[0].mean()),
                'dJ_fresh': float(fresh[k].mean() - fresh[0].mean()),
                'reached_same': float(same_r[k].mean()), 'reached_fresh': float(fresh_r[k].mean()),
                'lost_same': int(np.sum(same_r[0] & ~same_r[k])),
                'lost_fresh': int(np.sum(fresh_r[0] & ~fresh_r[k]))})
            r = rows_out[-1]
            print(f"[study] leak {leak:g} step {step:g}: dJ {r['dJ_same']:+.2f} (same draw) "
                  f"{r['dJ_fresh']:+.2f} (fresh)", flush=True)
    base = {'J_same': float(same[0].mean()), 'J_fresh': float(fresh[0].mean()),
            'reached_same': float(same_r[0].mean()), 'reached_fresh': float(fresh_r[0].mean())}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'study.json').write_text(json.dumps({
        'population': Path(a.population).name, 'classifiers': size, 'clipped': clipped,
        'draws': DRAWS, 'w_dist': a.w_dist, 'horizon': a.horizon, 'theta0': base,
        'rows': rows_out, 'seconds': time.perf_counter() - t0}, indent=1))
    lines = [f"# J along the surrogate gradient ({Path(a.population).name}, "
             f"{size} classifiers, {100 * clipped:.1f}% of outputs clipped)", '',
             f"theta0: J {base['J_same']:.2f} (draw {DRAWS[0]}, the gradient's), "
             f"{base['J_fresh']:.2f} (draw {DRAWS[1]}); reached {base['reached_same']:.2f} / "
             f"{base['reached_fresh']:.2f}. dJ: mean J of theta0 + a d minus theta0's; lost: "
             "targets theta0 reached and the step does not.", '',
             '| leak | step a | dJ same draw | dJ fresh draw | reached same | reached fresh '
             '| lost same | lost fresh |', '|---|---|---|---|---|---|---|---|']
    lines += [f"| {r['leak']:g} | {r['step']:g} | {r['dJ_same']:+.2f} | {r['dJ_fresh']:+.2f} | "
              f"{r['reached_same']:.2f} | {r['reached_fresh']:.2f} | {r['lost_same']} | "
              f"{r['lost_fresh']} |" for r in rows_out]
    pop = Path(a.population).resolve()
    try:
        pop = pop.relative_to(Path.cwd())
    except ValueError:
        pop = Path(pop.name)    # no machine's absolute path in the table
    lines += ['', f"`python studies/gradient_line.py --population {pop} --steps "
              f"{' '.join(f'{v:g}' for v in a.steps)} --leak {' '.join(f'{v:g}' for v in a.leak)} "
              f"--w-dist {a.w_dist:g} --horizon {a.horizon}` ({time.perf_counter() - t0:.0f} s)."]
    (out / 'table.md').write_text('\n'.join(lines) + '\n')
    print(f"[study] wrote {out / 'table.md'}", flush=True)


if __name__ == '__main__':
    main()
