"""One CEPS generation on the wire (ROS-free): mu, sigma and N sample seeds, no thetas.

The CEPS node publishes a generation on `/ceps/generation` (std_msgs/Float64MultiArray,
TRANSIENT_LOCAL, depth 1); every policy node of every worker rebuilds the samples it
needs as theta_i = mu + sigma * eps(seed_i) with noise.gaussian_vector (the seed trick
of Salimans et al. 2017). The policy variant of batch episode id e is v = e // M; a seed
of -1 means eps = 0 (theta = mu, to evaluate the mean itself). A line generation (the
gradient optimiser's line search) has step sizes instead: theta_v = mu + steps_v sigma,
sigma the search direction (D,); it is played on common noise (noise id = trial).

Flat layout, labelled dims: 'header' (HEADER_FIELDS), 'seeds' (N), 'mu' (D), 'sigma' (D or 1),
and 'steps' (N) for a line generation.
"""
from __future__ import annotations

import array
from dataclasses import dataclass

import numpy as np

from .noise import gaussian_vector

VERSION = 3
HEADER_FIELDS = ('version', 'iteration', 'M', 'N', 'D', 'sigma_size', 'gradient',
                 'w_dist', 'noise_std', 'decay', 'leak')


@dataclass
class Generation:
    """mu (D,), sigma (D,) or scalar (1,), seeds (N,) int (-1: the mean), M trials per sample;
    gradient: the policy nodes also return the surrogate's gradient of every episode
    (xcsf_policy_node.policy_gradient, on xcsf_policy/gradient), the surrogate's distance
    weight w_dist [J per m per step], the activation noise std the sims apply, the
    adjoint's decay per step (1: the exact gradient) and the leak through the clip (0: the
    exact gradient)."""

    iteration: int
    M: int
    seeds: np.ndarray
    mu: np.ndarray
    sigma: np.ndarray
    gradient: bool = False
    w_dist: float = 0.0
    noise_std: float = 0.0
    decay: float = 1.0
    leak: float = 0.0
    steps: np.ndarray | None = None

    def __post_init__(self):
        self.seeds = np.asarray(self.seeds, dtype=np.int64).ravel()
        self.mu = np.asarray(self.mu, dtype=np.float64).ravel()
        self.sigma = np.atleast_1d(np.asarray(self.sigma, dtype=np.float64)).ravel()
        if self.M < 1:
            raise ValueError(f"M must be >= 1, got {self.M}")
        if self.sigma.size not in (1, self.mu.size):
            raise ValueError(f"sigma must have 1 or D={self.mu.size} values, got {self.sigma.size}")
        if not (np.all(np.isfinite(self.mu)) and np.all(np.isfinite(self.sigma))):
            raise ValueError("mu and sigma must be finite")
        if np.any(self.seeds < -1):
            raise ValueError("seeds must be >= 0 (or -1 for the mean)")
        if self.steps is not None:
            self.steps = np.asarray(self.steps, dtype=np.float64).ravel()
            if self.steps.size != self.seeds.size or not np.all(np.isfinite(self.steps)):
                raise ValueError(f"a line generation needs {self.seeds.size} finite steps")

    @property
    def N(self) -> int:
        return int(self.seeds.size)

    @property
    def D(self) -> int:
        return int(self.mu.size)

    def variant_of(self, episode_ids: np.ndarray) -> np.ndarray:
        """Sample index v = id // M of batch episodes, (B,) -> (B,) int; raises if v >= N."""
        v = np.asarray(episode_ids, dtype=np.int64) // self.M
        if v.size and (v.min() < 0 or v.max() >= self.N):
            raise ValueError(f"episode ids map to variants outside [0, {self.N})")
        return v

    def theta(self, v: int) -> np.ndarray:
        """theta_v = mu + sigma * eps(seed_v) (line generation: mu + steps_v sigma), (D,)."""
        if self.steps is not None:
            return self.mu + self.steps[v] * self.sigma
        s = int(self.seeds[v])
        if s < 0:
            return self.mu.copy()
        return self.mu + self.sigma * gaussian_vector(s, self.D)

    def thetas(self, variants: np.ndarray) -> np.ndarray:
        """Samples for the given variant indices, (K,) -> (K, D)."""
        return np.stack([self.theta(int(v)) for v in variants]) if len(variants) else \
            np.zeros((0, self.D))

    # -- wire format
    def to_fields(self) -> tuple[list[tuple[str, int, int]], array.array]:
        head = np.array([VERSION, self.iteration, self.M, self.N, self.D, self.sigma.size,
                         float(self.gradient), self.w_dist, self.noise_std,
                         self.decay, self.leak], float)
        parts = [('header', head), ('seeds', self.seeds.astype(float)), ('mu', self.mu),
                 ('sigma', self.sigma)] + ([] if self.steps is None else [('steps', self.steps)])
        dims = [(name, a.size, a.size) for name, a in parts]
        return dims, array.array('d', np.concatenate([a for _, a in parts]).tobytes())

    @classmethod
    def from_fields(cls, dims: list[tuple[str, int, int]], data) -> 'Generation':
        buf = np.frombuffer(data, dtype=np.float64) if not isinstance(data, np.ndarray) \
            else np.asarray(data, dtype=np.float64)
        labels = [d[0] for d in dims]
        if labels not in (['header', 'seeds', 'mu', 'sigma'],
                          ['header', 'seeds', 'mu', 'sigma', 'steps']):
            raise ValueError(f"not a CEPS generation (dims {labels})")
        sizes = [int(d[1]) for d in dims]
        if sum(sizes) != buf.size or sizes[0] != len(HEADER_FIELDS):
            raise ValueError("generation message sizes do not match its data")
        head = buf[:sizes[0]]
        if int(head[0]) != VERSION:
            raise ValueError(f"generation version {int(head[0])}, expected {VERSION}")
        _, it, M, N, D, ss, grad = (int(v) for v in head[:-4])
        if (N, D, ss) != tuple(sizes[1:4]) or (len(sizes) > 4 and sizes[4] != N):
            raise ValueError("generation header disagrees with its layout")
        o = np.cumsum([0] + sizes)
        return cls(it, M, buf[o[1]:o[2]].astype(np.int64), buf[o[2]:o[3]].copy(),
                   buf[o[3]:o[4]].copy(), bool(grad), *(float(v) for v in head[-4:]),
                   steps=buf[o[4]:o[5]].copy() if len(sizes) > 4 else None)

    def to_msg(self, msg_type):
        from std_msgs.msg import MultiArrayDimension
        dims, data = self.to_fields()
        m = msg_type()
        m.layout.dim = [MultiArrayDimension(label=lb, size=s, stride=st) for lb, s, st in dims]
        m.data = data
        return m

    @classmethod
    def from_msg(cls, msg) -> 'Generation':
        return cls.from_fields([(d.label, d.size, d.stride) for d in msg.layout.dim], msg.data)
