"""The gradient optimiser (ROS-free): the surrogate's gradient through the closed loop gives
the direction, the paper's J decides the step; a local criterion protects the targets
already reached.

Each iteration first plays the current weights mu once on the M trials (a gradient
generation, episode noise of the iteration) and gets back, per episode, its result (J,
reached, ...) and the sparse gradient of its surrogate S (xcsf_policy_node.policy_gradient:
backpropagation through plant, muscles, XCSF prediction and input normalisation, on the
episode's own noise draw, so the reparameterisation is exact).

Local criterion (criterion 'protect'): g = sum_e g_e, then for every episode e that reached
its target and with g . g_e < 0, g -= (g . g_e / |g_e|^2) g_e (a few passes, PCGrad-style,
restricted to the protected episodes): to first order the step improves no target at the
expense of one already reached. 'sum' takes g as it is.

Step rules:
- 'line' (default): a line search along d = g / |g| on the same noise (common random
  numbers): a line generation plays mu + a_k d for a_k = s (1/4, 1/2, 1, 2); the best a_k
  is taken if its J beats mu's, and s becomes a_k (2 a_k when the longest step won);
  otherwise mu stays and s /= 4. s starts at step0 [weight-space norm]. J rises on every
  iteration's own noise; 5 M episodes per iteration.
- 'adam': Adam (beta1 0.9, beta2 0.999, eps 1e-8) on g / M, step size decaying by a cosine
  from lr at iteration 0 to lr / 10 at T: lr_t = lr (0.1 + 0.45 (1 + cos(pi t / T))); M
  episodes per iteration. Adam's per-coordinate scaling turns the few large components of
  this gradient into a sign-like step over every weight, which measured worse (README).

    gen = opt.ask()                        # gen.gradient: mu only; else a line generation
    opt.tell_gradient(results, grads)      # results (M, 5) by episode id, grads in that order
    opt.tell(J)                            # J (4,) of the line generation
"""
from __future__ import annotations

import numpy as np
from arm_sim_node.generation import Generation

from .optimizers import LINE_STEPS, CEPSConfig, _SearchBase, iteration_seeds

BETA1, BETA2, EPS = 0.9, 0.999, 1e-8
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


class GradientAscent(_SearchBase):
    """Gradient-directed ascent from theta0 (module docstring); history_J holds J of mu
    per iteration, history_step the step taken (0: rejected)."""

    kind = 'gradient'

    @property
    def width(self) -> int:
        return 1

    def __init__(self, cfg: CEPSConfig, theta0: np.ndarray):
        super().__init__(cfg, theta0)
        self.mu = self.theta0.copy()
        self.m = np.zeros_like(self.mu)
        self.v = np.zeros_like(self.mu)
        self.s = float(cfg.step0)
        self.direction: np.ndarray | None = None   # set between the two generations
        self.J_mu = np.nan
        self.history_step = np.zeros(0)
        self.last: dict = {}

    def _mean_sigma(self):
        return self.mu, np.zeros(1)

    def ask(self) -> Generation:
        if self.stop():
            raise RuntimeError("the search is finished (iteration == T)")
        if self._pending is None:
            _, self.noise_seed = iteration_seeds(self.cfg.seed, self.iteration, 1)
            if self.direction is None:
                self._pending = Generation(
                    self.iteration, self.cfg.M, np.array([-1]), self.mu, np.zeros(1),
                    gradient=True, w_dist=self.cfg.w_dist, noise_std=self.cfg.noise_std,
                    decay=self.cfg.decay)
            else:
                self._pending = Generation(self.iteration, self.cfg.M,
                                           np.zeros(len(LINE_STEPS), np.int64), self.mu,
                                           self.direction, steps=self.s * np.array(LINE_STEPS))
        return self._pending

    def tell_gradient(self, results: np.ndarray, grads) -> None:
        """results (M, 5) = (episode id, J, reached, steps, final distance) in id order;
        grads the episodes' EpisodeGradients in the same order."""
        gen = self.ask()
        if not gen.gradient:
            raise RuntimeError("the pending generation is a line search: tell(J)")
        results = np.asarray(results, dtype=np.float64)
        if results.shape != (self.cfg.M, 5) or grads.episodes != self.cfg.M:
            raise ValueError(f"need results and gradients of {self.cfg.M} episodes")
        protect = results[:, 2] > 0.5 if self.cfg.criterion == 'protect' else None
        g, info = combine(grads, self.dim // (grads.grad.shape[1] * grads.grad.shape[2]),
                          protect)
        self.J_mu = float(results[:, 1].mean())
        self.last = {'surrogate': float(np.mean(grads.surrogate)),
                     'reached': float(np.mean(results[:, 2])),
                     'grad_norm': float(np.linalg.norm(g) / self.cfg.M), **info}
        self._consider(self.mu, self.J_mu, gen.iteration)
        self._pending = None
        if self.cfg.step_rule == 'adam':
            self._adam(g / self.cfg.M)
            self._finish(self.last['lr'])
        else:
            n = float(np.linalg.norm(g))
            self.direction = g / n if n > 0 else np.zeros_like(g)

    def tell(self, J: np.ndarray) -> None:
        """J (len(LINE_STEPS),) of the pending line generation."""
        gen = self.ask()
        if gen.gradient:
            raise RuntimeError("the gradient search is told with tell_gradient(results, grads)")
        J = np.asarray(J, dtype=np.float64).ravel()
        if J.shape != (gen.N,) or not np.all(np.isfinite(J)):
            raise ValueError(f"tell needs {gen.N} finite values, got shape {J.shape}")
        k = int(np.argmax(J))
        step = 0.0
        if J[k] > self.J_mu:
            step = float(gen.steps[k])
            self._consider(gen.theta(k), float(J[k]), gen.iteration)
            self.mu = gen.theta(k)
            self.s = step * (2.0 if k == len(J) - 1 else 1.0)
        else:
            self.s /= 4.0
        self.last.update({'line_J': J.tolist(), 'step': step, 'next_step': self.s})
        self.direction, self._pending = None, None
        self._finish(step)

    def _consider(self, theta: np.ndarray, J: float, iteration: int) -> None:
        if J > self.best_J:
            self.best_J, self.best_theta, self.best_iteration = J, theta.copy(), iteration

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

    def _update(self, gen, X, J):   # the steps are taken in tell / tell_gradient
        raise NotImplementedError

    def progress(self) -> dict:
        return {**super().progress(), **self.last}

    def state_dict(self):
        return {**super().state_dict(), 'mu': self.mu, 'm': self.m, 'v': self.v,
                's': np.array(self.s), 'J_mu': np.array(self.J_mu),
                'history_step': self.history_step,
                'direction': np.zeros(0) if self.direction is None else self.direction}

    def load_state(self, state):
        super().load_state(state)
        self.mu = np.array(state['mu'], dtype=np.float64)
        self.m = np.array(state['m'], dtype=np.float64)
        self.v = np.array(state['v'], dtype=np.float64)
        self.s, self.J_mu = float(state['s']), float(state['J_mu'])
        self.history_step = np.array(state['history_step'], dtype=np.float64).ravel()
        d = np.array(state['direction'], dtype=np.float64)
        self.direction = d if d.size else None
