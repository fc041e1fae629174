"""One CEPS generation on the wire (ROS-free): mu, sigma and N sample seeds, no thetas.

The CEPS node publishes a generation on `/ceps/generation` (std_msgs/Float64MultiArray,
TRANSIENT_LOCAL, depth 1); every policy node of every worker rebuilds the samples it
needs as theta_i = mu + sigma * eps(seed_i) with noise.gaussian_vector (the seed trick
of Salimans et al. 2017). The policy variant of batch episode id e is v = e // M; a seed
of -1 means eps = 0 (theta = mu, to evaluate the mean itself). A line generation (the
gradient optimiser's line search) has step sizes instead: theta_v = mu + steps_v sigma,
sigma the search direction (D,); it is played on common noise (noise id = trial). A trial
line generation (the gradient optimiser's distill rule) has one direction per trial instead,
sparse over weight blocks: theta_(v, j) = mu + steps_v dir_j for the episodes of trial j.
A gradient generation with states set (the distill rule's mu, differentiated) also gets the
episodes' states back with their gradients; a trial line always does.
A played-only generation with `record` set (the distill rule's first) is also kept by the
policy nodes: each records the episodes it answered and their results. A gradient generation
of mu alone with `recorded` = k >= 0 (the distill rule's winner, which is that generation's
variant k: the same weights on the same common noise) is then answered from those records:
episode j is the recorded episode k M + j, differentiated without being played again.

Flat layout, labelled dims: 'header' (HEADER_FIELDS), 'seeds' (N), 'mu' (D), 'sigma' (D or 1),
'steps' (N) for a line generation, and for a trial line 'doff' (M+1), 'dcls' (K), 'dval'
(K B): trial j's direction is dval's blocks doff[j]:doff[j+1], at weight blocks dcls (of B
weights each: theta[c B:(c+1) B]).
"""
from __future__ import annotations

import array
from dataclasses import dataclass

import numpy as np

from .noise import gaussian_vector

VERSION = 6
HEADER_FIELDS = ('version', 'iteration', 'M', 'N', 'D', 'sigma_size', 'gradient',
                 'w_dist', 'noise_std', 'decay', 'leak', 'states', 'w_close', 'record',
                 'recorded')


LABELS = ['header', 'seeds', 'mu', 'sigma', 'steps', 'doff', 'dcls', 'dval']


def _check_dirs(off, cls, val, M: int, D: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    off = np.asarray(off, np.int64).ravel()
    cls = np.asarray(cls, np.int64).ravel()
    val = np.asarray(val, np.float64)
    if val.ndim < 2:   # flat: K blocks of B values (B = 1 when K = 0)
        val = val.reshape(len(cls), -1) if len(cls) else val.reshape(0, 1)
    B = int(np.prod(val.shape[1:]))
    if len(val) != len(cls):
        raise ValueError(f"trial directions need one block of values per block index "
                         f"({len(cls)}), got {len(val)}")
    val = val.reshape(len(val), B)
    if off.size != M + 1 or off[0] != 0 or off[-1] != len(cls) or np.any(np.diff(off) < 0):
        raise ValueError(f"trial directions need M+1 = {M + 1} increasing offsets over "
                         f"{len(cls)} blocks")
    if B < 1 or D % B or (len(cls) and (cls.min() < 0 or cls.max() >= D // B)):
        raise ValueError(f"trial direction blocks must index D / B = {D // max(B, 1)} blocks")
    if not np.all(np.isfinite(val)):
        raise ValueError("trial directions must be finite")
    return off, cls, val


@dataclass
class Generation:
    """mu (D,), sigma (D,) or scalar (1,), seeds (N,) int (-1: the mean), M trials per sample;
    gradient: the policy nodes also return the surrogate's gradient of every episode
    (xcsf_policy_node.policy_gradient, on xcsf_policy/gradient), the surrogate's distance
    weight w_dist [J per m per step], the activation noise std the sims apply, the
    adjoint's decay per step (1: the exact gradient) and the leak through the clip (0: the
    exact gradient); states: the gradient answers carry the episodes' states too; w_close
    the surrogate's weight of the closest approach [J per m]; record: the policy nodes keep
    this played-only generation's episodes; recorded = k >= 0: this gradient generation of
    mu alone is variant k of the iteration's recorded generation (-1: played anew)."""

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
    trial_dirs: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    """(off (M+1,), blocks (K,), values (K, B)) of a trial line generation, else None."""
    states: bool = False
    w_close: float = 0.0
    record: bool = False
    recorded: int = -1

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
        if self.trial_dirs is not None:
            self.trial_dirs = _check_dirs(*self.trial_dirs, self.M, self.D)
            if self.steps is None:
                raise ValueError("a trial line generation needs steps")
        self.recorded = int(self.recorded)
        if self.recorded < -1:
            raise ValueError(f"recorded must be a variant index >= 0 (or -1), got {self.recorded}")
        if self.recorded >= 0 and not (self.gradient and self.N == 1 and self.steps is None):
            raise ValueError("a recorded generation is mu alone, differentiated")
        if self.record and (self.gradient or self.recorded >= 0):
            raise ValueError("record is for a played-only generation")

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

    def trial_direction(self, j: int) -> np.ndarray:
        """Trial j's direction (D,) of a trial line generation."""
        off, cls, val = self.trial_dirs
        B = val.shape[1]
        d = np.zeros((self.D // B, B))
        d[cls[off[j]:off[j + 1]]] = val[off[j]:off[j + 1]]
        return d.ravel()

    def theta(self, v: int) -> np.ndarray:
        """theta_v = mu + sigma * eps(seed_v) (line generation: mu + steps_v sigma), (D,)."""
        if self.trial_dirs is not None:
            raise ValueError("a trial line generation has one theta per variant and trial")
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
                         self.decay, self.leak, float(self.states), self.w_close,
                         float(self.record), float(self.recorded)], float)
        parts = [('header', head), ('seeds', self.seeds.astype(float)), ('mu', self.mu),
                 ('sigma', self.sigma)] + ([] if self.steps is None else [('steps', self.steps)])
        if self.trial_dirs is not None:
            off, cls, val = self.trial_dirs
            parts += [('doff', off.astype(float)), ('dcls', cls.astype(float)),
                      ('dval', val.ravel())]
        dims = [(name, a.size, a.size) for name, a in parts]
        return dims, array.array('d', np.concatenate([a for _, a in parts]).tobytes())

    @classmethod
    def from_fields(cls, dims: list[tuple[str, int, int]], data) -> 'Generation':
        buf = np.frombuffer(data, dtype=np.float64) if not isinstance(data, np.ndarray) \
            else np.asarray(data, dtype=np.float64)
        labels = [d[0] for d in dims]
        if labels not in (LABELS[:4], LABELS[:5], LABELS):
            raise ValueError(f"not a CEPS generation (dims {labels})")
        sizes = [int(d[1]) for d in dims]
        if sum(sizes) != buf.size or sizes[0] != len(HEADER_FIELDS):
            raise ValueError("generation message sizes do not match its data")
        head = buf[:sizes[0]]
        if int(head[0]) != VERSION:
            raise ValueError(f"generation version {int(head[0])}, expected {VERSION}")
        h = dict(zip(HEADER_FIELDS, head))
        it, M, N, D, ss = (int(h[k]) for k in ('iteration', 'M', 'N', 'D', 'sigma_size'))
        if (N, D, ss) != tuple(sizes[1:4]) or (len(sizes) > 4 and sizes[4] != N):
            raise ValueError("generation header disagrees with its layout")
        o = np.cumsum([0] + sizes)
        dirs = None
        if len(sizes) > 5:
            K = sizes[6]
            if sizes[5] != M + 1 or (K and sizes[7] % K) or (not K and sizes[7]):
                raise ValueError("trial directions disagree with their layout")
            dirs = (buf[o[5]:o[6]].astype(np.int64), buf[o[6]:o[7]].astype(np.int64),
                    buf[o[7]:o[8]].reshape(K, -1) if K else np.zeros((0, 1)))
        return cls(it, M, buf[o[1]:o[2]].astype(np.int64), buf[o[2]:o[3]].copy(),
                   buf[o[3]:o[4]].copy(), bool(h['gradient']),
                   *(float(h[k]) for k in ('w_dist', 'noise_std', 'decay', 'leak')),
                   steps=buf[o[4]:o[5]].copy() if len(sizes) > 4 else None, trial_dirs=dirs,
                   states=bool(h['states']), w_close=float(h['w_close']),
                   record=bool(h['record']), recorded=int(h['recorded']))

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
