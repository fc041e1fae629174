"""Compile every numba kernel of the project once and store it in numba's on-disk cache.

Run by `make setup` after the build, so that no node process compiles at run time
(a cold compile costs seconds per process on a 2-core machine and would delay a node's
first answer), and before every test session and experiment (conftest.py,
ceps_node.experiment; 1.5 s when nothing changed): a process that compiles a kernel
computes results ~1e-14 away from one that loads it from the cache (numba builds the
cached object code apart from the in-process JIT; measured on the demonstrations and the
policy gradient), while cache-loaded code agrees bit for bit across processes and
checkouts. Exercises the same code paths as the nodes, on tiny inputs.
"""
from __future__ import annotations

import time

import numpy as np


def main() -> None:
    t0 = time.perf_counter()
    from arm_sim_node import episodes, plant, task
    tt = task.test_targets()
    const = lambda s, i: np.full((len(s), 6), 0.1)  # noqa: E731
    episodes.run_episodes(const, tt.q[:3], horizon=3)
    episodes.run_episodes(const, np.repeat(tt.q, 20, 0)[:plant.PARALLEL_MIN_BATCH + 8], horizon=2)
    print(f"warm: plant {time.perf_counter() - t0:.1f} s", flush=True)

    from qops_node.dataset import generate_demonstrations
    from qops_node.planner import PlannerSettings
    ds = generate_demonstrations(task.targets_from_xy(np.array([[0.0, 0.45], [-0.1, 0.4]])),
                                 settings=PlannerSettings(durations=(60, 90)), horizon=200)
    print(f"warm: qops {time.perf_counter() - t0:.1f} s", flush=True)

    from xcsf_policy_node.config import XCSFConfig
    from xcsf_policy_node.policy import XCSFPolicy, normalise_states
    from xcsf_policy_node.xcsf import XCSF
    model = XCSF(6, 6, XCSFConfig(max_size=50, iterations=300)).fit(
        normalise_states(ds.states), ds.actions, rng=0)
    X = normalise_states(ds.states[:64])
    model.predict(X)
    model.predict(X[:1])
    thetas = np.stack([model.get_theta()] * 2)
    model.predict_variants(X, np.arange(len(X)) % 2, thetas)
    pol = XCSFPolicy(model)
    episodes.run_episodes(pol, tt.q[:4], horizon=3)                       # serial sliced
    episodes.run_episodes(pol, np.repeat(tt.q[:4], 20, 0), horizon=2)     # parallel sliced
    XCSF(2, 1, XCSFConfig(max_size=20, iterations=100)).fit(
        np.random.default_rng(0).uniform(-1, 1, (50, 2)), np.zeros((50, 1)), rng=0).predict(
        np.zeros((3, 2)))
    print(f"warm: xcsf {time.perf_counter() - t0:.1f} s", flush=True)

    from arm_sim_node.noise import episode_keys
    from xcsf_policy_node import policy_gradient as pg
    keys = episode_keys(0, np.arange(3))
    r = episodes.run_episodes(pol, tt.q[:3], keys=keys, horizon=4, record=True)
    pg.episode_gradients(model, model.get_theta(), pg.Recorded.from_arrays(r.states, r.steps,
                                                                            keys))
    print(f"warm: policy gradient {time.perf_counter() - t0:.1f} s (numba kernels cached)",
          flush=True)


if __name__ == '__main__':
    main()
