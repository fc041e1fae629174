"""What the experiment's stages hand the report, ROS-free: the XCSF training seeds of
over_seeds, one seed's rows, the figure trajectories, the training's progress lines and the
wall-time note."""
from __future__ import annotations

import numpy as np

from arm_sim_node.plant import forward_kinematics
from arm_sim_node.task import reduced_indices
from qops_node import dataset as demos

from . import report
from .experiment_config import Config, node_parameters


def training_seeds(cfg: Config) -> list[int]:
    """experiment.seeds as XCSF train_seed values, the config's own first (ValueError if a
    given list does not start with it)."""
    x = cfg.node('xcsf_policy')
    own = int(x.get('train_seed', node_parameters('xcsf_policy')['train_seed'].default))
    pool = max(int(x.get('train_candidates', 1)), int(x.get('train_runs', 1)))
    seeds = cfg.experiment.seed_list(own, pool)
    if seeds[0] != own:
        raise ValueError(f"experiment.seeds {seeds} must start with xcsf_policy.train_seed {own} "
                         "(the report's own run)")
    return seeds


def seed_run(seed: int, per_target: dict, test, search_s: float | None = None) -> dict:
    """One seed's {'seed', 'table1', 'noise_averaged', 'search_s'} (report.over_seeds's
    input; search_s: wall time of its policy search [s], None where none ran)."""
    red = reduced_indices(test)
    return {'seed': int(seed), 'search_s': search_s, 'table1': report.table1_of(per_target, red),
            'noise_averaged': report.noise_averaged(
                {row: {'J': per_target[row]['J_draws'], 'reached': per_target[row]['reached_draws']}
                 for row in ('xcsf', 'ceps', *report.OPTIONAL_ROWS) if row in per_target}, red)}


def training_line(p: dict) -> str | None:
    """A progress line of xcsf_policy/progress (learning, run selection or support radius),
    or None."""
    if 'iteration' in p:
        return ((f"run {p['run']}/{p['runs']}: " if p.get('runs', 1) > 1 else '') +
                f"{p['iteration']}/{p['iterations']} iterations, {p['size']} classifiers, "
                f"error {p['mean_error']:.4f}")
    if p.get('selecting'):
        return f"selection: seeds {p['seeds']}, J {p['J']:.2f} on the validation targets"
    if p.get('support'):
        return f"support radius {p['radius']}: J {p['J']:.2f} on the workspace targets"
    if p.get('done'):
        parts = ([f"kept seeds {p['kept_seeds']} of {p['candidates']} "
                  f"(J {p['selection_J']:.2f})"] if 'kept_seeds' in p else []) + \
                ([f"support radius {p['support_radius']}"] if 'support_scores' in p else [])
        return '; '.join(parts) or None
    return None


def trajectories(ds: demos.Dataset, ids) -> list[dict]:
    out = []
    for i in ids:
        s = ds.states[ds.episode == i]
        out.append({'xy': forward_kinematics(s[:, 2:4]).tolist(), 'target': ds.target_xy[i].tolist(),
                    'reached': bool(ds.reached[i])})
    return out


def policy_trajectories(ev: dict, test_xy: np.ndarray, ids) -> list[dict]:
    """The figure trajectories of a policy's evaluation (Pipeline.evaluate): end-effector
    path, target and reached flag per recorded test target."""
    return [{'xy': ev['traj'][i].tolist(), 'target': test_xy[i].tolist(),
             'reached': bool(ev['reached'][i])} for i in ids if i in ev['traj']]


def wall_timings(wall: float, cached: list[str]) -> dict:
    """experiment_wall [s] of this run; with cached stages, which ones (the stage times
    of the report are those of the runs that computed them)."""
    if not cached:
        return {'experiment_wall': wall}
    return {'experiment_wall': wall,
            'experiment_wall_note': f"this run only; {len(cached)} stages came from the "
                                    f"cache: {', '.join(cached)}"}
