"""Wire format of a worker's episode gradients (ROS-free): xcsf_policy/gradient.

One std_msgs/Float64MultiArray per finished share, labelled dims:
'header' (version, iteration, E, n+1, m), 'results' (E x 5: the sim's result rows, episode id
first), 'surrogate' (E), 'off' (E+1), 'cls' (K), 'grad' (K (n+1) m): the EpisodeGradients of
the E episodes in the order of the result rows. The answer to a generation with states set
(the distill rule's mu, differentiated) adds 'soff' (E+1) and 'states' (R x 6): each
episode's rows (q*, x_t) for t = 0 .. T_e, the last one the state after its last step; the
answer to a trial line (the distill rule's last generation) has these and no gradient rows
(K = 0).
Integers travel as float64 (exact below 2^53).
"""
from __future__ import annotations

import array

import numpy as np

from .policy_gradient import EpisodeGradients

VERSION = 1
LABELS = ['header', 'results', 'surrogate', 'off', 'cls', 'grad']


def to_fields(iteration: int, results: np.ndarray, grads: EpisodeGradients
              ) -> tuple[list[tuple[str, int, int]], array.array]:
    E = grads.episodes
    n1, m = grads.grad.shape[1], grads.grad.shape[2]
    results = np.asarray(results, np.float64).reshape(E, 5)
    parts = [np.array([VERSION, iteration, E, n1, m], float), results.ravel(),
             grads.surrogate, grads.off.astype(float), grads.cls.astype(float), grads.grad.ravel()]
    labels = list(LABELS)
    if grads.states is not None:
        parts += [grads.soff.astype(float), grads.states.ravel()]
        labels += ['soff', 'states']
    dims = [(lb, a.size, a.size) for lb, a in zip(labels, parts)]
    return dims, array.array('d', np.concatenate(parts).tobytes())


def from_fields(dims: list[tuple[str, int, int]], data) -> tuple[int, np.ndarray,
                                                                   EpisodeGradients]:
    """(iteration, results (E, 5), EpisodeGradients); ValueError on a malformed message."""
    buf = np.frombuffer(data, dtype=np.float64) if not isinstance(data, np.ndarray) \
        else np.asarray(data, dtype=np.float64)
    labels = [d[0] for d in dims]
    if labels not in (LABELS, LABELS + ['soff', 'states']):
        raise ValueError(f"not an episode-gradient message (dims {[d[0] for d in dims]})")
    sizes = [int(d[1]) for d in dims]
    if sum(sizes) != buf.size or sizes[0] != 5:
        raise ValueError("gradient message sizes do not match its data")
    o = np.cumsum([0] + sizes)
    part = [buf[o[k]:o[k + 1]] for k in range(len(sizes))]
    version, it, E, n1, m = (int(v) for v in part[0])
    if version != VERSION:
        raise ValueError(f"gradient message version {version}, expected {VERSION}")
    K = sizes[4]
    if sizes[1] != 5 * E or sizes[2] != E or sizes[3] != E + 1 or sizes[5] != K * n1 * m:
        raise ValueError("gradient message header disagrees with its layout")
    off = part[3].astype(np.int64)
    if off[0] != 0 or off[-1] != K or np.any(np.diff(off) < 0):
        raise ValueError("gradient message offsets are not a CSR over its rows")
    soff = states = None
    if len(sizes) > 6:
        soff = part[6].astype(np.int64)
        if sizes[6] != E + 1 or sizes[7] % 6 or soff[0] != 0 or soff[-1] != sizes[7] // 6 \
                or np.any(np.diff(soff) < 1):
            raise ValueError("gradient message states are not a CSR over its episodes")
        states = part[7].reshape(-1, 6).copy()
    return it, part[1].reshape(E, 5).copy(), EpisodeGradients(
        part[2].copy(), off, part[4].astype(np.int64), part[5].reshape(K, n1, m).copy(),
        soff, states)


def to_msg(msg_type, iteration: int, results: np.ndarray, grads: EpisodeGradients):
    from std_msgs.msg import MultiArrayDimension
    dims, data = to_fields(iteration, results, grads)
    msg = msg_type()
    msg.layout.dim = [MultiArrayDimension(label=lb, size=s, stride=st) for lb, s, st in dims]
    msg.data = data
    return msg


def from_msg(msg) -> tuple[int, np.ndarray, EpisodeGradients]:
    return from_fields([(d.label, d.size, d.stride) for d in msg.layout.dim], msg.data)
