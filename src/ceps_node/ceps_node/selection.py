"""`final: select`: the policy a search returns, chosen on fresh noise draws (ROS-free).

`final: best` returns the policy with the best J on its own iteration's draw (one draw
per trial): the best of ~T such estimates, an optimistic one, and on the distill rule's
seed 2 a policy that had lost 3 J on the reduced set to targets that flip under other
draws. Under `final: select` the search keeps its `select_candidates` best policies
(`Candidates`: each iteration's best, ranked by that J, distinct policies only; always
kept, so a finished search can be asked for any `final`), and at the end plays each on
`select_draws` more draws of every trial (noise seed `selection_noise_seed(seed)`, not
any iteration's; every candidate meets the same noise: common random numbers) and
returns the best by mean J there. It costs K S M episodes once (5 x 5 x 121 = 3,025: ~3
iterations of the distill rule). studies/distill_selection.py measured the rule in
process (docs/ceps_node.md, "Which of the search's policies to return").
"""
from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
from arm_sim_node.generation import Generation

SELECT_STREAM = 0x5E1EC7
"""Second word of the selection draws' seed sequence [seed, SELECT_STREAM]: no iteration's
(iterations use [seed, t], t < 10,000)."""


def _digest(theta: np.ndarray) -> str:
    return hashlib.sha1(np.ascontiguousarray(theta, dtype=np.float64).tobytes()).hexdigest()


@dataclass
class _Candidate:
    theta: np.ndarray
    J: float
    iteration: int
    key: str      # digest of theta: the same policy offered again is known


class Candidates:
    """The k best distinct policies of a search: at most one per iteration (its best),
    ranked by J on that iteration's draw; a policy offered again (a kept mu evaluated on a
    later draw) keeps its first iteration and its best J."""

    def __init__(self, k: int):
        self.k = int(k)
        self._kept: list[_Candidate] = []     # best J first

    def __len__(self) -> int:
        return len(self._kept)

    @property
    def thetas(self) -> list[np.ndarray]:
        return [c.theta for c in self._kept]

    @property
    def J(self) -> list[float]:
        return [c.J for c in self._kept]

    @property
    def iterations(self) -> list[int]:
        return [c.iteration for c in self._kept]

    def offer(self, theta: np.ndarray, J: float, iteration: int) -> None:
        """Iteration's best policy theta (D,) with its J on that iteration's draw."""
        key = _digest(theta)
        same = next((c for c in self._kept if c.key == key), None) or \
            next((c for c in self._kept if c.iteration == iteration), None)
        if same is None:
            self._kept.append(_Candidate(np.array(theta, dtype=np.float64), float(J),
                                         int(iteration), key))
        elif same.key == key:
            same.J = max(same.J, float(J))
        elif J > same.J:   # a better policy of the same iteration
            same.theta, same.J, same.key = np.array(theta, dtype=np.float64), float(J), key
        self._kept = sorted(self._kept, key=lambda c: -c.J)[:self.k]

    def state_dict(self, dim: int) -> dict[str, np.ndarray]:
        return {'cand_theta': np.array(self.thetas).reshape(len(self), dim),
                'cand_J': np.array(self.J, dtype=np.float64),
                'cand_iteration': np.array(self.iterations, dtype=np.int64)}

    def load_state(self, state: dict) -> None:
        """From state_dict's arrays (absent in an older checkpoint: none kept)."""
        th = np.asarray(state.get('cand_theta', np.zeros((0, 0))), dtype=np.float64)
        J = np.asarray(state.get('cand_J', []), dtype=np.float64).ravel()
        it = np.asarray(state.get('cand_iteration', []), dtype=np.int64).ravel()
        self._kept = [_Candidate(t, float(j), int(i), _digest(t))
                      for t, j, i in zip(th[:self.k], J[:self.k], it[:self.k])]


def selection_noise_seed(seed: int) -> int:
    """Noise seed of the selection draws of a run with this seed."""
    return int(np.random.default_rng([int(seed), SELECT_STREAM]).integers(2 ** 53))


def play_draws(evaluate, theta: np.ndarray, q: np.ndarray, noise_seed: int, draws: int,
               iteration: int = 0) -> np.ndarray:
    """Result rows (K n, 5) of policy theta (D,) on K = draws noise draws of each target of
    q (n, 2), in id order: episode k n + j is draw k of target j (noise by id and seed, as
    the experiment's evaluation plays them), one generation of one policy."""
    gen = Generation(iteration, draws * len(q), np.array([-1]), theta, np.zeros(1))
    return evaluate.results(gen, noise_seed, q_trials=np.tile(q, (draws, 1)))


def select_policy(opt, evaluate, on_candidate: Callable[[dict], None] | None = None,
                  should_stop: Callable[[], bool] | None = None) -> dict:
    """Play every candidate of opt (a finished search) on cfg.select_draws draws of each of
    evaluate's trials (evaluate.q_trials (M, 2)), set opt.selection and return it:
    {iterations, J_train, J_select, reached_select (K,), chosen (index), noise_seed,
    draws, episodes, seconds}. on_candidate gets {selection: c (1-based), of: K,
    policy_iteration, J_train, J_select, reached_select} after each candidate."""
    from .search import Cancelled
    cands, S = opt.candidates, opt.cfg.select_draws
    if not (hasattr(evaluate, 'results') and hasattr(evaluate, 'q_trials')):
        raise ValueError("final 'select' needs an evaluator that plays trials (results(gen, "
                         "noise_seed, q_trials=...) and q_trials): InProcessEvaluator or the "
                         "ceps node's")
    if not len(cands):
        raise ValueError("final 'select': the search kept no candidate policies (a "
                         "checkpoint written before they were kept); rerun the search")
    q = np.asarray(evaluate.q_trials, dtype=np.float64)
    seed, t0 = selection_noise_seed(opt.cfg.seed), time.perf_counter()
    J, reached = [], []
    for c, theta in enumerate(cands.thetas):
        if should_stop is not None and should_stop():
            raise Cancelled(f"stopped during the selection (candidate {c + 1}/{len(cands)})")
        res = play_draws(evaluate, theta, q, seed, S, opt.iteration)
        J.append(float(res[:, 1].mean()))
        reached.append(float(res[:, 2].mean()))
        if on_candidate is not None:
            on_candidate({'selection': c + 1, 'of': len(cands),
                          'policy_iteration': cands.iterations[c], 'J_train': cands.J[c],
                          'J_select': J[-1], 'reached_select': reached[-1]})
    chosen = int(np.argmax(J))   # ties: the better J on its own draw
    opt.selection = {'iterations': list(cands.iterations), 'J_train': list(cands.J),
                     'J_select': J, 'reached_select': reached, 'chosen': chosen,
                     'noise_seed': seed, 'draws': S, 'episodes': len(cands) * S * len(q),
                     'seconds': time.perf_counter() - t0}
    return opt.selection
