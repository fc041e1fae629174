"""XCSF runs chosen by how their policies reach validation targets in closed loop.

A run's policy depends on its seed far more than its training error shows (report.json's
over_seeds of results/default: the spread of the best-of-8 across pools of seeds).
`~/train` can learn K candidate runs and keep the merge (merged_runs.merge) of those whose
policy does best on *validation targets*: targets drawn uniformly over the disc of two
standard deviations around the demonstrated targets (the region the policy was taught, the
paper's reduced set is its test-grid part), never the test targets themselves. Each
candidate's episodes are played on the arm_sim_node plant in process, with the simulator's
noise model (same seed, same score).

The same closed-loop score chooses the radius of the policy's demonstration support
(support.py) on *workspace* validation targets, uniform over the joint box: the region of
the paper's full test set, whose grid targets are never used either.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from arm_sim_node.episodes import run_episodes
from arm_sim_node.plant import DEFAULT, ArmParams
from arm_sim_node.task import reachable_targets

from .merged_runs import merge
from .policy import XCSFPolicy
from .support import Support
from .xcsf import XCSF


def validation_targets(target_xy: np.ndarray, n: int, seed: int, radius_sd: float = 2.0,
                       params: ArmParams = DEFAULT) -> np.ndarray:
    """n joint targets (n, 2) [rad] uniform over the disc centred on the mean of target_xy
    (E, 2) [m] with radius radius_sd x their standard deviation (RMS over x and y),
    rejection-sampled to those reachable elbow-positive inside the joint box."""
    xy = np.unique(np.asarray(target_xy, dtype=float).reshape(-1, 2), axis=0)
    if len(xy) < 2:
        raise ValueError("validation targets need at least two distinct demonstrated targets")
    centre, radius = xy.mean(0), radius_sd * float(np.sqrt(xy.var(0).mean()))
    rng = np.random.default_rng(seed)

    def disc() -> np.ndarray:
        c = rng.uniform(-1.0, 1.0, (4 * n, 2))
        return c[np.sum(c * c, 1) <= 1.0] * radius + centre
    name = f"validation disc of radius {radius:.3f} m around {centre.round(3).tolist()}"
    return reachable_targets(name, n, disc, params).q


def workspace_targets(n: int, seed: int, params: ArmParams = DEFAULT) -> np.ndarray:
    """n joint targets (n, 2) [rad] uniform over the joint box (all reachable)."""
    if n < 1:
        raise ValueError(f"need at least one workspace target, got {n}")
    rng = np.random.default_rng(seed)
    return rng.uniform(params.q_min, params.q_max, (n, 2))


def choose_support(model: XCSF, points: np.ndarray, radii: Sequence[float],
                   score: Callable[[XCSF], float],
                   on_score: Callable[[float, float], None] | None = None) -> dict[float, float]:
    """Give model the support of the training inputs points (S, n) whose radius in radii
    (0: no support, act everywhere) scores best; returns {radius: score} (on_score(radius,
    score) after each). One radius: set without scoring."""
    radii = [float(r) for r in radii]
    if not radii or any(not (np.isfinite(r) and r >= 0) for r in radii):
        raise ValueError(f"support radii must be finite and >= 0 (0: none), got {radii}")
    base = None if all(r == 0 for r in radii) else Support(points, max(radii))
    supports = {r: None if r == 0 else base.with_radius(r) for r in radii}
    scores: dict[float, float] = {}
    for r, support in supports.items():
        model.support = support
        if len(radii) > 1:
            scores[r] = score(model)
            if on_score is not None:
                on_score(r, scores[r])
    model.support = supports[max(scores, key=scores.get) if scores else radii[0]]
    return scores


def closed_loop_J(model: XCSF, q_targets: np.ndarray, *, draws: int, seed: int,
                  noise_std: float, params: ArmParams = DEFAULT) -> float:
    """Mean J of model's policy over `draws` noise draws of episodes toward q_targets (n, 2)
    (episode ids d n + j, noise seed `seed`)."""
    q = np.tile(np.asarray(q_targets, dtype=float), (draws, 1))
    return float(run_episodes(XCSFPolicy(model, params=params), q, seed=seed,
                              noise_std=noise_std, params=params).J.mean())


@dataclass
class Selection:
    """The kept runs (indices into the candidates, in the order they were added) and every
    score computed on the way: {candidate indices (sorted tuple): mean J}."""

    kept: list[int]
    scores: dict[tuple[int, ...], float]

    @property
    def score(self) -> float:
        return self.scores[tuple(sorted(self.kept))]


def greedy_selection(models: Sequence[XCSF], score: Callable[[XCSF], float], keep: int,
                     on_score: Callable[[tuple[int, ...], float], None] | None = None,
                     finalists: int | None = None) -> Selection:
    """Forward selection: every candidate scored alone; from the `finalists` best of them
    (default all), the best one, then, while fewer than `keep` runs are kept, the finalist
    whose addition to the merge scores best, if it raises the score.
    score(model) -> higher is better; on_score(indices, value) after each evaluation."""
    if not models or keep < 1 or (finalists is not None and finalists < 1):
        raise ValueError("need at least one candidate, keep >= 1 and finalists >= 1")
    scores: dict[tuple[int, ...], float] = {}

    def of(idx: list[int]) -> float:
        key = tuple(sorted(idx))
        if key not in scores:
            scores[key] = score(merge([models[i] for i in key]))
            if on_score is not None:
                on_score(key, scores[key])
        return scores[key]

    ranked = sorted(range(len(models)), key=lambda i: -of([i]))[:finalists]
    kept = ranked[:1]
    while len(kept) < min(keep, len(ranked)):
        best = max((i for i in ranked if i not in kept), key=lambda i: of(kept + [i]))
        if of(kept + [best]) <= of(kept):
            break
        kept.append(best)
    return Selection(kept, scores)
