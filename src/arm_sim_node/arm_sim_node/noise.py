"""Counter-based Gaussian noise: eps(key, step, muscle), independent of how episodes are batched.

Each episode owns a 64-bit key; its noise at step t for muscle m is a pure function of
(key, t, m) (a SplitMix64 hash fed to Box-Muller). So an episode plays the same noise
whether it runs alone, in a batch of 12,100, or on another worker process, and a run is
reproduced from its seed alone. Keys are derived from (seed, episode id).
"""
from __future__ import annotations

import numba
import numpy as np

from .fastmath import log_unit, sincos_2pi

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_INV_2_53 = 1.0 / 9007199254740992.0


@numba.njit(cache=True, inline='always')
def _mix64(z):
    z = (z ^ (z >> numba.uint64(30))) * numba.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> numba.uint64(27))) * numba.uint64(0x94D049BB133111EB)
    return z ^ (z >> numba.uint64(31))


@numba.njit(cache=True, inline='always')
def normal_pair_from_counter(key, t, j):
    """Two independent standard normal deviates for (key: uint64, step t, pair j):
    muscles 2j and 2j+1 (Box-Muller on two hashed uniforms)."""
    c = numba.uint64(t) * numba.uint64(8) + numba.uint64(j)
    h1 = _mix64(key + c * numba.uint64(0x9E3779B97F4A7C15))
    h2 = _mix64(h1 ^ numba.uint64(0xD1B54A32D192ED03))
    u1 = ((h1 >> numba.uint64(11)) + numba.uint64(1)) * _INV_2_53  # (0, 1]
    u2 = (h2 >> numba.uint64(11)) * _INV_2_53
    r = np.sqrt(-2.0 * log_unit(u1))
    sa, ca = sincos_2pi(u2)   # branch-free (fastmath.py): the plant kernel vectorises
    return r * ca, r * sa


@numba.njit(cache=True, inline='always')
def normal_from_counter(key, t, m):
    """Standard normal deviate for (key: uint64, step t, muscle m)."""
    e0, e1 = normal_pair_from_counter(key, t, m // 2)
    return e0 if m % 2 == 0 else e1


@numba.njit(cache=True)
def _noise_block(keys, t0, steps, n):
    out = np.empty((keys.shape[0], steps, n))
    for b in range(keys.shape[0]):
        for s in range(steps):
            for m in range(n):
                out[b, s, m] = normal_from_counter(keys[b], t0 + s, m)
    return out


def episode_noise(keys: np.ndarray, t0: int = 0, steps: int = 1, n: int = 6) -> np.ndarray:
    """Standard normal noise of episodes, (B,) uint64 keys -> (B, steps, n), steps t0.."""
    return _noise_block(np.ascontiguousarray(keys, dtype=np.uint64), int(t0), int(steps), int(n))


@numba.njit(cache=True)
def _keys(seed, ids):
    out = np.empty(ids.shape[0], dtype=np.uint64)
    s = _mix64(numba.uint64(seed) ^ numba.uint64(0x5851F42D4C957F2D))
    for i in range(ids.shape[0]):
        out[i] = _mix64(s + numba.uint64(ids[i]) * numba.uint64(0x9E3779B97F4A7C15))
    return out


def episode_keys(seed: int, episode_ids: np.ndarray | int) -> np.ndarray:
    """Noise keys of episodes, (seed, ids (B,) non-negative ints) -> (B,) uint64.

    Episode ids are the caller's stable numbering (e.g. sample * M + target in CEPS)."""
    ids = np.atleast_1d(np.asarray(episode_ids, dtype=np.int64))
    if seed < 0 or np.any(ids < 0):
        raise ValueError("seed and episode ids must be non-negative")
    return _keys(np.uint64(seed % 2 ** 64), ids.astype(np.uint64))


def gaussian_vector(seed: int, dim: int, dtype=np.float64) -> np.ndarray:
    """eps(seed): the standard normal vector (dim,) of a parameter sample.

    The seed trick of distributed evolution strategies: theta_i = mu + sigma * eps(seed_i),
    rebuilt bit-identically by every process that knows mu, sigma and seed_i."""
    return np.random.default_rng(int(seed)).standard_normal(int(dim), dtype=dtype)
