"""The gradient optimiser (ROS-free): the surrogate's gradient through the closed loop gives
the direction, the paper's J decides the step; a local criterion protects the targets
already reached.

Each iteration plays one gradient generation on the M trials (the episode noise of the
iteration, common to its variants): the current weights mu and, after the first iteration,
mu + a_k d along the last direction d; it gets back, per episode, its result (J, reached, ...)
and the sparse gradient of its surrogate S (xcsf_policy_node.policy_gradient:
backpropagation through plant, muscles, XCSF prediction and input normalisation, on the
episode's own noise draw, so the reparameterisation is exact).

Local criterion, at the direction (criterion) and at the step (accept):
- criterion 'protect': g = sum_e g_e, then for every episode e that reached its target
  and with g . g_e < 0, g -= (g . g_e / |g_e|^2) g_e (a few passes, PCGrad-style,
  restricted to the protected episodes): to first order the step improves no target at
  the expense of one already reached;
- accept 'protect' (line rule; distill: the scale of its shared step): the trials mu
  reached are one group, and a step is
  admissible only if their mean J drops by at most protect_tol (`admissible`; common noise
  makes it a paired comparison); the best admissible variant wins (mu always is one), and
  only admissible variants compete for the best policy so far (final 'best'). Measured on
  the paper population it stalls the search: per trial (every reached trial kept) no step
  of norm >= 0.0016 passed, by the group at protect_tol 0 two tiny steps in 8 iterations.
criterion 'sum' takes g as it is; accept 'mean' (default) the best variant by mean J.

Step rules:
- 'line': the variants are mu + a d for a in (0, s/4, s/2, s, 2s), d = g / |g| the
  normalised direction of the last iteration (common random numbers: every variant meets
  the same noise). The best variant by J becomes mu, and its own gradient the next
  direction; s becomes the winning a (2a when the longest step won), or s / 4 when mu
  itself won, never below step_min. s starts at step0 [weight-space norm]. 5 M episodes
  per iteration (M in the first), in one batch per worker: the lock-step cost per step is
  paid once.
- 'distill' (default): per-target steps distilled into one population
  (xcsf_policy_node.distill).
  Each iteration plays three generations on one noise draw. (1) mu + c Delta for c in (0,
  DISTILL_SCALES), Delta the last iteration's shared step (skipped in the first), played
  only; the best by mean J becomes mu (accept 'protect': the best admissible one, as for
  the line rule). (2) mu alone again, differentiated, its states back:
  the same episodes bit for bit (common noise), so the backward pass, the costly part, runs
  for the winner only; with record_winner (default) they are not played again: (1) is
  recorded (Generation.record) and (2) asks for its winner's records (Generation.recorded).
  Each trial's own gradient there, normalised, is its direction dir_j.
  (3) A trial line: every trial j plays mu + a dir_j for a in step0 LINE_STEPS, its own line
  search (a = 0 is mu's episode of (2)), and its states come back; trial j keeps its best
  a_j, by J if one of its variants reached the target, else by J minus the surrogate's
  distance costs (J cannot tell two misses apart). Delta = the one change that
  reproduces, at the states each trial visited under its own step, that step's outputs
  (least squares; a trial with a_j = 0 asks to keep its outputs: the local criterion; the
  states of the trials mu reached weigh reached_weight, those of the trials mu missed whose
  line kept a_j = 0 missed_weight, 0 (the default) leaving them out).
  9 M episodes per iteration (8 M with record_winner), M of them differentiated.
- 'adam': Adam (beta1 0.9, beta2 0.999, eps 1e-8) on g / M, step size decaying by a cosine
  from lr at iteration 0 to lr / 10 at T: lr_t = lr (0.1 + 0.45 (1 + cos(pi t / T))); M
  episodes per iteration. Adam's per-coordinate scaling turns the few large components of
  this gradient into a sign-like step over every weight, which measured worse (README).

    gen = opt.ask()                        # a gradient generation: N variants, M trials
    opt.tell_gradient(results, grads)      # results (N M, 5) by episode id, grads in that order
    opt.tell_results(results)              # distill's played-only generation (not gen.gradient)
"""
from __future__ import annotations

import time

import numpy as np
from arm_sim_node.generation import Generation

from .optimizers import LINE_STEPS, CEPSConfig, _SearchBase, iteration_seeds
from .search import sample_means

BETA1, BETA2, EPS = 0.9, 0.999, 1e-8
DISTILL_SCALES = (0.5, 1.0, 2.0)
"""Factors of the distilled step Delta tried at the next iteration (with 0: mu itself)."""
PASSES = 3
"""Projection passes of the 'protect' criterion."""


def step_size(cfg: CEPSConfig, t: int) -> float:
    """Adam's step size at iteration t: cosine from lr to lr / 10 over T iterations."""
    return float(cfg.lr * (0.1 + 0.45 * (1.0 + np.cos(np.pi * t / cfg.T))))


def combine(grads, size: int, protect: np.ndarray | None, passes: int = PASSES
            ) -> tuple[np.ndarray, dict]:
    """Update direction (D,) from per-episode gradients (policy_gradient.EpisodeGradients);
    protect (E,) bool: episodes whose gradient the direction must not oppose (None: the plain
    sum). Returns (g, info) with info the number of projections and of protected episodes."""
    g = grads.total(size).reshape((size,) + grads.grad.shape[1:])
    info = {'protected': 0, 'projections': 0}
    if protect is None:
        return g.ravel(), info
    eps = np.flatnonzero(protect)
    info['protected'] = int(eps.size)
    for _ in range(passes):
        moved = 0
        for e in eps:
            a, b = grads.off[e], grads.off[e + 1]
            cls, ge = grads.cls[a:b], grads.grad[a:b]
            nn = float(np.sum(ge * ge))
            dot = float(np.sum(g[cls] * ge))
            if nn > 0 and dot < -1e-12 * nn:
                g[cls] -= (dot / nn) * ge
                moved += 1
        info['projections'] += moved
        if not moved:
            break
    return g.ravel(), info


def admissible(J: np.ndarray, reached: np.ndarray, tol: float) -> np.ndarray:
    """Variants (N,) bool of a line generation that protect row 0 (mu): J, reached (N, M)
    per variant and trial (common noise). The trials mu reached are one group: a variant is
    admissible when their mean J is at least mu's - tol (a paired comparison). Row 0 always
    is; with no trial reached, every variant is."""
    J, reached = np.asarray(J, np.float64), np.asarray(reached, bool)
    keep = reached[0]
    if not keep.any():
        return np.ones(len(J), bool)
    return (J[:, keep] - J[0, keep]).mean(axis=1) >= -tol


def trial_scores(J: np.ndarray, reached: np.ndarray, states: np.ndarray, soff: np.ndarray,
                 w_dist: float, w_close: float = 0.0) -> np.ndarray:
    """Score (N, M) of a trial line's variants by which each trial keeps its step: J (N, M)
    where one of the trial's variants reached its target, else J minus the surrogate's
    distance costs, w_dist sum_t gamma^t d(x_{t+1}) + w_close min_t d(x_{t+1}) (J cannot tell
    two misses apart). states (R, 6) rows (q*, x_t), t = 0 .. T_e, of episode e = v M + j,
    CSR soff (N M + 1,)."""
    from arm_sim_node.plant import forward_kinematics
    from arm_sim_node.task import TASK
    N, M = J.shape
    E = N * M
    episode = np.repeat(np.arange(E), np.diff(soff))
    t = np.arange(len(states)) - soff[episode]      # row t holds x_t, t = 0 .. T_e
    d = np.linalg.norm(forward_kinematics(states[:, 2:4]) - forward_kinematics(states[:, :2]),
                       axis=1)
    later = t > 0                                   # the cost counts d(x_{t+1}), t < T
    dist = np.bincount(episode[later], TASK.gamma ** (t[later] - 1) * d[later], minlength=E)
    miss = w_dist * dist
    if w_close:
        close = np.full(E, np.inf)
        np.minimum.at(close, episode[later], d[later])
        miss = miss + w_close * close
    return np.where(np.asarray(reached).any(axis=0), J, J - miss.reshape(N, M))


def trial_weights(best: np.ndarray, reached: np.ndarray, reached_weight: float = 1.0,
                  missed_weight: float = 1.0) -> np.ndarray:
    """Weight (M,) of each trial's states in the distillation: reached_weight where mu
    reached (M,) bool, missed_weight where mu missed and the trial's line kept mu (best
    (M,) its chosen variant, 0 = mu), 1 for a miss that moved (0: the trial's states are
    left out)."""
    reached = np.asarray(reached, bool)
    w = np.where(reached, float(reached_weight), 1.0)
    w[(np.asarray(best) == 0) & ~reached] = float(missed_weight)
    return w


class GradientAscent(_SearchBase):
    """Gradient-directed ascent from theta0 (module docstring); history_J holds J of mu
    per iteration, history_step the step taken (0: rejected)."""

    kind = 'gradient'
    per_trial = True     # the distill rule's played-only generation: tell_results

    @property
    def width(self) -> int:
        return 1

    def __init__(self, cfg: CEPSConfig, theta0: np.ndarray, model=None):
        super().__init__(cfg, theta0)
        if cfg.step_rule == 'distill' and model is None:
            raise ValueError("the distill rule needs the population (model)")
        self.model = model
        self._trial: dict | None = None   # distill: the iteration's trial line, when asked
        self._replay = False   # distill: mu (the winner of (1)) to differentiate next
        self._winner = 0       # distill: its variant in (1)
        self._step = 0.0       # distill: the scale of Delta that won (1)
        self.mu = self.theta0.copy()
        self.m = np.zeros_like(self.mu)
        self.v = np.zeros_like(self.mu)
        self.s = float(cfg.step0)
        self.direction: np.ndarray | None = None   # the line of the next iteration
        self.J_mu = np.nan
        self.history_step = np.zeros(0)
        self._episodes = 0   # played so far (line: M in the first iteration, 5 M after)
        self.last: dict = {}

    def _mean_sigma(self):
        return self.mu, np.zeros(1)

    def ask(self) -> Generation:
        if self.stop():
            raise RuntimeError("the search is finished (T iterations, or patience run out)")
        if self._pending is None:
            _, self.noise_seed = iteration_seeds(self.cfg.seed, self.iteration, 1)
            if self._trial is not None:   # distill (3): each trial's own line
                self._pending = Generation(
                    self.iteration, self.cfg.M, np.zeros(len(LINE_STEPS), np.int64),
                    self.mu, np.zeros(1), gradient=True, w_dist=self.cfg.w_dist,
                    w_close=self.cfg.w_close, noise_std=self.cfg.noise_std,
                    steps=self.cfg.step0 * np.array(LINE_STEPS), trial_dirs=self._trial['dirs'])
                return self._pending
            distill = self.cfg.step_rule == 'distill'
            gradient = True
            if self.direction is None or self._replay:   # mu alone (distill: with states)
                seeds, sigma, steps = np.array([-1]), np.zeros(1), None
            elif distill:                # mu and scales of the distilled step, played only
                steps = np.array((0.0,) + DISTILL_SCALES)
                seeds, sigma, gradient = np.zeros(len(steps), np.int64), self.direction, False
            else:                        # mu and the line along the last direction
                steps = self.s * np.array((0.0,) + LINE_STEPS)
                seeds, sigma = np.zeros(len(steps), np.int64), self.direction
            record = distill and not gradient and self.cfg.record_winner   # (1), kept
            recorded = self._winner if self._replay and self.cfg.record_winner else -1  # (2)
            self._pending = Generation(
                self.iteration, self.cfg.M, seeds, self.mu, sigma, gradient=gradient,
                w_dist=self.cfg.w_dist, noise_std=self.cfg.noise_std, decay=self.cfg.decay,
                leak=self.cfg.leak, steps=steps, states=distill and gradient,
                w_close=self.cfg.w_close, record=record, recorded=recorded)
        return self._pending

    def tell_gradient(self, results: np.ndarray, grads) -> None:
        """results (N M, 5) = (episode id, J, reached, steps, final distance) in id order;
        grads the episodes' EpisodeGradients in the same order."""
        gen = self.ask()
        M = self.cfg.M
        results = np.asarray(results, dtype=np.float64)
        if results.shape != (gen.N * M, 5) or grads.episodes != gen.N * M:
            raise ValueError(f"need results and gradients of {gen.N * M} episodes")
        if gen.trial_dirs is not None:
            return self._tell_trials(gen, results, grads)
        if self.cfg.step_rule == 'distill':
            return self._tell_mu(gen, results, grads)
        J = results[:, 1].reshape(gen.N, M).mean(axis=1)
        self._episodes += gen.N * M
        ok, k = self._accept(gen, results, J)
        if self.cfg.step_rule == 'adam':
            k = 0
        mine = np.arange(k * M, (k + 1) * M)
        res, grads = results[mine], grads.subset(mine)
        protect = res[:, 2] > 0.5 if self.cfg.criterion == 'protect' else None
        g, info = combine(grads, self.dim // (grads.grad.shape[1] * grads.grad.shape[2]),
                          protect)
        self.J_mu = float(J[0])
        self.last = {'surrogate': float(np.mean(grads.surrogate)),
                     'reached': float(np.mean(res[:, 2])),
                     'grad_norm': float(np.linalg.norm(g) / M), **info}
        self._pending = None
        if self.cfg.step_rule == 'adam':
            self._adam(g / M)
            self._finish(self.last['lr'])
            return
        step = 0.0 if gen.steps is None else float(gen.steps[k])
        if gen.steps is not None:
            self.mu = gen.theta(k)
            self.s = max(step * (2.0 if k == gen.N - 1 else 1.0) if k > 0 else self.s / 4.0,
                         self.cfg.step_min)
            self.last.update({'line_J': J.tolist(), 'admissible': ok.tolist(), 'step': step,
                              'next_step': self.s})
        n = float(np.linalg.norm(g))
        self.direction = g / n if n > 0 else np.zeros_like(g)
        self._finish(step)

    def _accept(self, gen: Generation, results: np.ndarray, J: np.ndarray
                ) -> tuple[np.ndarray, int]:
        """The variants (N,) bool a step may take (accept 'protect' on a generation with
        steps: `admissible`; else all) and the best of them by J (N,); the admissible ones
        compete for the best policy so far, the best is a candidate of `final: select`."""
        M = self.cfg.M
        ok = np.ones(gen.N, bool)
        if gen.steps is not None and self.cfg.accept == 'protect':
            ok = admissible(results[:, 1].reshape(gen.N, M),
                            results[:, 2].reshape(gen.N, M) > 0.5, self.cfg.protect_tol)
        for v in np.flatnonzero(ok):
            self._consider(gen.theta(int(v)), float(J[v]), gen.iteration)
        k = int(np.argmax(np.where(ok, J, -np.inf)))
        self._offer(gen.theta(k), float(J[k]), gen.iteration)
        return ok, k

    # -- distill rule
    def tell_results(self, results: np.ndarray) -> None:
        """The distill rule's first generation (played only): results (N M, 5) = (episode id,
        J, reached, steps, final distance) in id order. The best scale by mean J (under
        accept 'protect': among the admissible ones, mu always is) becomes mu,
        differentiated next."""
        gen = self.ask()
        if gen.gradient:
            raise RuntimeError("a gradient generation is told with tell_gradient(results, grads)")
        M = self.cfg.M
        results = np.asarray(results, dtype=np.float64)
        if results.shape != (gen.N * M, 5) or \
                not np.array_equal(results[:, 0], np.arange(gen.N * M)):
            raise ValueError(f"need the result rows of episodes 0..{gen.N * M - 1} in order")
        J = sample_means(results[:, 0], results[:, 1], gen.N, M)   # as the evaluator's mean
        self._episodes += gen.N * M
        ok, k = self._accept(gen, results, J)
        self.J_mu = float(J[0])
        self.mu, self._step, self._winner = gen.theta(k), float(gen.steps[k]), k
        self.last = {'line_J': J.tolist(), 'admissible': ok.tolist(), 'step': self._step}
        self._replay, self._pending = True, None

    def _tell_mu(self, gen: Generation, results: np.ndarray, grads) -> None:
        """The distill rule's mu, differentiated (the first iteration: its only evaluation):
        the trial line's directions and its step 0."""
        M = self.cfg.M
        self._episodes += M if gen.recorded < 0 else 0   # recorded: not played again
        if not self._replay:   # the first iteration
            self.J_mu, self._step, self.last = float(results[:, 1].mean()), 0.0, {}
            self._consider(gen.theta(0), self.J_mu, gen.iteration)
            self._offer(gen.theta(0), self.J_mu, gen.iteration)
        size = self.dim // (grads.grad.shape[1] * grads.grad.shape[2])
        self.last.update({'surrogate': float(np.mean(grads.surrogate)),
                          'reached': float(np.mean(results[:, 2])),
                          'grad_norm': float(np.linalg.norm(grads.total(size)) / M)})
        self._replay, self._pending = False, None
        self._ask_trials(results, grads, self._step)

    def _ask_trials(self, res: np.ndarray, grads, scale: float) -> None:
        """After mu's differentiated episodes: each trial's normalised gradient at mu (sparse,
        a trial without gradient rows has none) for the trial line, asked next; mu's results
        (M, 5) and states stand for its step a = 0."""
        if grads.states is None:
            raise ValueError("the distill rule's mu needs the episodes' states")
        E, B = grads.episodes, grads.grad.shape[1] * grads.grad.shape[2]
        val = grads.grad.reshape(len(grads.cls), B)
        per_row = np.repeat(np.arange(E), np.diff(grads.off))
        norm = np.sqrt(np.bincount(per_row, np.sum(val * val, axis=1), minlength=E))
        val = val / np.where(norm > 0, norm, 1.0)[per_row, None]
        self._trial = {'dirs': (grads.off.copy(), grads.cls.copy(), val), 'scale': scale,
                       'mu': (res, grads.soff, grads.states)}
        self.last['scale'] = scale

    def _tell_trials(self, gen: Generation, results: np.ndarray, grads) -> None:
        """After the trial line: each trial's step (a = 0: mu's differentiated episode),
        distilled into the next Delta."""
        from xcsf_policy_node.distill import distill
        if grads.states is None:
            raise ValueError("a trial line's answer needs the episodes' states")
        M = self.cfg.M
        self._episodes += gen.N * M
        res0, soff0, S0 = self._trial['mu']
        results = np.concatenate([res0, results])
        N, steps = gen.N + 1, np.r_[0.0, gen.steps]
        J = results[:, 1].reshape(N, M)
        reached = results[:, 2].reshape(N, M) > 0.5
        S, soff = np.concatenate([S0, grads.states]), np.r_[soff0, grads.soff[1:] + soff0[-1]]
        score = trial_scores(J, reached, S, soff, self.cfg.w_dist, self.cfg.w_close)
        best = np.argmax(score, axis=0)                       # each trial's own line search
        ids = best * M + np.arange(M)
        tw = trial_weights(best, reached[0], self.cfg.reached_weight, self.cfg.missed_weight)
        rows = [np.arange(soff[e], soff[e + 1] - 1) if tw[j] > 0 else np.arange(0)
                for j, e in enumerate(ids)]                         # decision states
        trial = np.concatenate([np.full(len(r), j) for j, r in enumerate(rows)])
        t0 = time.perf_counter()
        w = None if np.all(tw[tw > 0] == 1.0) else tw[trial]
        delta, info = distill(self.model, S[np.concatenate(rows)], trial,
                              self._trial['dirs'], steps[best], weight=w)
        self.direction = delta
        self.last.update({'trials_moved': int(np.sum(best > 0)),
                          'trials_left_out': int(np.sum(tw == 0)),
                          'trial_gain': float(np.mean(score[best, np.arange(M)] - score[0])),
                          'distill_rows': info['rows'], 'distill_misfit': info['misfit'],
                          'delta_norm': float(np.linalg.norm(delta)),
                          'distill_s': time.perf_counter() - t0})
        scale, self._trial, self._pending = self._trial['scale'], None, None
        self._finish(scale)

    def _finish(self, step: float) -> None:
        self.history_J = np.vstack([self.history_J, [[self.J_mu]]])
        self.history_mean_J = np.append(self.history_mean_J, np.nan)
        self.history_step = np.append(self.history_step, step)
        self.iteration += 1

    def _adam(self, g: np.ndarray) -> None:
        t = self.iteration + 1
        self.m = BETA1 * self.m + (1 - BETA1) * g
        self.v = BETA2 * self.v + (1 - BETA2) * g * g
        mhat, vhat = self.m / (1 - BETA1 ** t), self.v / (1 - BETA2 ** t)
        lr = step_size(self.cfg, self.iteration)
        self.mu = self.mu + lr * mhat / (np.sqrt(vhat) + EPS)
        self.last['lr'] = lr

    @property
    def episodes(self) -> int:
        return self._episodes

    def progress(self) -> dict:
        return {**super().progress(), **self.last}

    def state_dict(self):
        return {**super().state_dict(), 'mu': self.mu, 'm': self.m, 'v': self.v,
                's': np.array(self.s), 'J_mu': np.array(self.J_mu),
                'history_step': self.history_step, 'episodes': np.array(self._episodes),
                'direction': np.zeros(0) if self.direction is None else self.direction}

    def load_state(self, state):
        super().load_state(state)
        self.mu = np.array(state['mu'], dtype=np.float64)
        self.m = np.array(state['m'], dtype=np.float64)
        self.v = np.array(state['v'], dtype=np.float64)
        self.s, self.J_mu = float(state['s']), float(state['J_mu'])
        self.history_step = np.array(state['history_step'], dtype=np.float64).ravel()
        self._episodes = int(state.get('episodes', 0))
        d = np.array(state['direction'], dtype=np.float64)
        self.direction = d if d.size else None
