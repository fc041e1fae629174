"""Plant speed: noisy steps per second of ArmBatch (the simulator's batch path) at B = 1,
121 and 12,100, beside the raw fused kernel and a plain-numpy baseline (plant.step with
numpy noise, reach test and J bookkeeping) measured in the same run.

    python -m bench.run plant
"""
from __future__ import annotations

import os
import time

import numpy as np

from arm_sim_node import plant
from arm_sim_node.episodes import ArmBatch
from arm_sim_node.noise import episode_keys
from arm_sim_node.task import TASK, test_targets

SIZES = (1, 121, 12100)
SECONDS = float(os.environ.get('BENCH_PLANT_SECONDS', '1.0'))
"""Time per measurement [s] (best of 3 repeats is reported)."""

TARGETS = {
    'plant_steps_per_s': '>= 1e7 steps/s at B = 12100 (2 cores)',
    'plant_steps_per_s_kernel': 'raw batch_step_inplace (no bookkeeping), for reference',
    'plant_steps_per_s_numpy': 'baseline: plain numpy (~4e6 at B = 12100)',
}


def _targets(B: int) -> np.ndarray:
    q = test_targets().q
    return q[np.arange(B) % len(q)]


def _rate(run_steps, B: int, seconds: float = SECONDS) -> float:
    """Best of 3: run_steps(n) plays n steps of B episodes; returns steps/s."""
    run_steps(2)   # warm-up (jit, caches)
    n = 1
    while True:    # calibrate: n steps take about seconds / 3
        t0 = time.perf_counter()
        run_steps(n)
        dt = time.perf_counter() - t0
        if dt > seconds / 6 or n > 10 ** 7:
            break
        n *= 2
    n = max(1, int(n * (seconds / 3) / dt))
    best = 0.0
    for _ in range(3):
        t0 = time.perf_counter()
        run_steps(n)
        best = max(best, n * B / (time.perf_counter() - t0))
    return best


def armbatch_rate(B: int) -> float:
    """ArmBatch.step with zero activation; no target is at the start posture, and the
    horizon is beyond the run, so all B episodes stay active."""
    env = ArmBatch(horizon=10 ** 9)
    env.reset(np.tile([2.0, 2.5], (B, 1)), episode_keys(1, np.arange(B)))
    u = np.full((B, 6), 0.05)

    def run(n):
        for _ in range(n):
            env.step(u)
        assert len(env.active) == B
    return _rate(run, B)


def kernel_rate(B: int) -> float:
    x = plant.start_state(B)
    u, keys = np.full((B, 6), 0.05), episode_keys(1, np.arange(B))
    t, tg = np.zeros(B, np.int64), plant.forward_kinematics(_targets(B))
    pv, e, d = plant.DEFAULT.as_vector(), np.empty(B), np.empty(B)

    def run(n):
        for _ in range(n):
            plant.batch_step_inplace(x, u, keys, t, tg, pv, 0.02, e, d)
            t[:] += 1
    return _rate(run, B)


def numpy_rate(B: int) -> float:
    """The straightforward numpy episode step: noise, plant.step, distance, J."""
    rng = np.random.default_rng(0)
    x = plant.start_state(B)
    u, tg = np.full((B, 6), 0.05), plant.forward_kinematics(_targets(B))
    J = np.zeros(B)
    state = {'x': x, 'h': 0}

    def run(n):
        for _ in range(n):
            eps = 0.02 * rng.standard_normal((B, 6))
            state['x'] = plant.step(state['x'], u, eps)
            dist = np.linalg.norm(plant.forward_kinematics(state['x'][:, :2]) - tg, axis=1)
            g = TASK.gamma ** state['h']
            J[:] += g * (np.where(dist <= TASK.reach_radius, TASK.beta, 0.0)
                         - TASK.alpha * np.sum(np.clip(u, 0, 1) ** 2, 1))
            state['h'] += 1
    return _rate(run, B)


def run() -> dict:
    out = {'plant_steps_per_s': {}, 'plant_steps_per_s_kernel': {}, 'plant_steps_per_s_numpy': {}}
    for B in SIZES:
        out['plant_steps_per_s'][str(B)] = round(armbatch_rate(B))
        out['plant_steps_per_s_kernel'][str(B)] = round(kernel_rate(B))
        out['plant_steps_per_s_numpy'][str(B)] = round(numpy_rate(B))
    out['plant_threads'] = int(__import__('numba').get_num_threads())
    return out


if __name__ == '__main__':
    import json
    print(json.dumps(run(), indent=1))
