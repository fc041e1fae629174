"""The gradient optimiser (ROS-free): Adam on the surrogate's gradient through the closed loop,
with a local criterion that protects the targets already reached.

Each iteration plays the current weights mu once on the M trials (episode noise of the
iteration, as for CEPS) and gets back, per episode, its result (J, reached, ...) and the
sparse gradient of its surrogate S (xcsf_policy_node.policy_gradient: backpropagation
through plant, muscles, XCSF prediction and input normalisation, on the episode's own
noise draw, so the reparameterisation is exact). J is what the search reports and keeps
the best policy by; S is what it climbs.

Local criterion (criterion 'protect'): g = sum_e g_e, then for every episode e that reached
its target this iteration and with g . g_e < 0, g -= (g . g_e / |g_e|^2) g_e (a few passes,
PCGrad-style, restricted to the protected episodes): to first order the step improves no
target at the expense of one already reached. 'sum' takes g as it is.

Step: Adam (beta1 0.9, beta2 0.999, eps 1e-8) on g / M with the step size decaying by a
cosine from lr at iteration 0 to lr / 10 at T: lr_t = lr (0.1 + 0.45 (1 + cos(pi t / T))).

    opt = GradientAscent(cfg, theta0)
    gen = opt.ask()                        # mu only, gen.gradient = True
    opt.tell_gradient(results, grads)      # results (M, 5) by episode id, grads in that order
"""
from __future__ import annotations

import numpy as np
from arm_sim_node.generation import Generation

from .optimizers import CEPSConfig, _SearchBase, iteration_seeds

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
    """Adam ascent of the surrogate from theta0, one evaluation of mu per iteration."""

    kind = 'gradient'

    @property
    def width(self) -> int:
        return 1

    def __init__(self, cfg: CEPSConfig, theta0: np.ndarray):
        super().__init__(cfg, theta0)
        self.mu = self.theta0.copy()
        self.m = np.zeros_like(self.mu)
        self.v = np.zeros_like(self.mu)
        self._step: tuple | None = None
        self.last: dict = {}

    def _mean_sigma(self):
        return self.mu, np.zeros(1)

    def ask(self) -> Generation:
        if self.stop():
            raise RuntimeError("the search is finished (iteration == T)")
        if self._pending is None:
            _, self.noise_seed = iteration_seeds(self.cfg.seed, self.iteration, 1)
            self._pending = Generation(self.iteration, self.cfg.M, np.array([-1]), self.mu,
                                       np.zeros(1), gradient=True,
                                       w_dist=self.cfg.w_dist, noise_std=self.cfg.noise_std)
        return self._pending

    def tell(self, J: np.ndarray) -> None:
        if self._step is None:
            raise RuntimeError("the gradient search is told with tell_gradient(results, grads)")
        super().tell(J)

    def tell_gradient(self, results: np.ndarray, grads) -> None:
        """results (M, 5) = (episode id, J, reached, steps, final distance) in id order;
        grads the episodes' EpisodeGradients in the same order."""
        results = np.asarray(results, dtype=np.float64)
        if results.shape != (self.cfg.M, 5) or grads.episodes != self.cfg.M:
            raise ValueError(f"need results and gradients of {self.cfg.M} episodes")
        protect = results[:, 2] > 0.5 if self.cfg.criterion == 'protect' else None
        g, info = combine(grads, self.dim // (grads.grad.shape[1] * grads.grad.shape[2]),
                          protect)
        self._step = (g / self.cfg.M, info, float(np.mean(grads.surrogate)),
                      float(np.mean(results[:, 2])))
        try:
            self.tell(np.array([results[:, 1].mean()]))
        finally:
            self._step = None

    def _update(self, gen, X, J):
        g, info, S, reached = self._step
        t = self.iteration + 1
        self.m = BETA1 * self.m + (1 - BETA1) * g
        self.v = BETA2 * self.v + (1 - BETA2) * g * g
        mhat, vhat = self.m / (1 - BETA1 ** t), self.v / (1 - BETA2 ** t)
        lr = step_size(self.cfg, self.iteration)
        self.mu = self.mu + lr * mhat / (np.sqrt(vhat) + EPS)
        self.last = {'surrogate': S, 'reached': reached, 'grad_norm': float(np.linalg.norm(g)),
                     'lr': lr, **info}

    def progress(self) -> dict:
        return {**super().progress(), **self.last}

    def state_dict(self):
        return {**super().state_dict(), 'mu': self.mu, 'm': self.m, 'v': self.v}

    def load_state(self, state):
        super().load_state(state)
        self.mu = np.array(state['mu'], dtype=np.float64)
        self.m = np.array(state['m'], dtype=np.float64)
        self.v = np.array(state['v'], dtype=np.float64)
