"""Wire format of batch mode (ROS-free): many episodes per message, standard types only.

Every batch message is a std_msgs/Float64MultiArray holding a row-major [rows, fields]
table (layout.dim[0] = 'episode', layout.dim[1] = 'field'); the first column of every
table is the episode id (a caller-chosen non-negative integer, exact in float64).

| topic (relative to the worker's namespace) | rows | fields |
|---|---|---|
| arm/batch/request      (controller/CEPS -> sim) | B episodes to start | REQUEST_FIELDS |
| arm/batch/states       (sim -> controllers)     | A active episodes   | STATE_FIELDS   |
| arm/batch/muscle_activation (controller -> sim) | A active episodes   | COMMAND_FIELDS |
| arm/batch/result       (sim -> anyone)          | B finished episodes | RESULT_FIELDS  |

Episode noise keys are noise.episode_keys(seed, noise_id) with the seed and noise id of
the request row (the noise id is optional and defaults to the episode id; `request_keys`),
so a result never depends on which worker or batch played the episode; episodes that
share (seed, noise id) see the same activation noise (common random numbers, for comparing
policies). A command row (id, t, u) applies to episode id at step t; in lock-step the sim advances the batch
once a command for every active episode at the current step has arrived.
"""
from __future__ import annotations

import array

import numpy as np

from .noise import episode_keys

REQUEST_FIELDS = ('episode', 'seed', 'q_target1', 'q_target2', 'noise_id')
REQUEST_MIN_FIELDS = 4
"""A request may leave out its last field (noise_id = episode id)."""
STATE_FIELDS = ('episode', 't', 'q_target1', 'q_target2', 'q1', 'q2', 'qdot1', 'qdot2')
COMMAND_FIELDS = ('episode', 't', 'u1', 'u2', 'u3', 'u4', 'u5', 'u6')
RESULT_FIELDS = ('episode', 'J', 'reached', 'steps', 'final_distance')


def request_keys(request: np.ndarray) -> np.ndarray:
    """Noise keys (B,) uint64 of request rows (B, 4 or 5): episode_keys(seed, noise id),
    the noise id defaulting to the episode id (rows already validated)."""
    req = np.asarray(request, dtype=np.float64)
    seeds = req[:, 1]
    noise = (req[:, 4] if req.shape[1] > 4 else req[:, 0]).astype(np.int64)
    keys = np.empty(len(req), dtype=np.uint64)
    for s in np.unique(seeds):   # loop over distinct seeds, not over episodes
        m = seeds == s
        keys[m] = episode_keys(int(s), noise[m])
    return keys


def table_to_msg_fields(table: np.ndarray) -> tuple[list[tuple[str, int, int]], array.array]:
    """(rows, k) float table -> (dims as (label, size, stride), data buffer) for a
    Float64MultiArray; array.array over the bytes is ~10x faster than a list."""
    t = np.ascontiguousarray(table, dtype=np.float64)
    if t.ndim != 2:
        raise ValueError(f"batch table must be 2-D, got shape {t.shape}")
    r, k = t.shape
    return [('episode', r, r * k), ('field', k, k)], array.array('d', t.tobytes())


def table_from_msg_fields(dims: list[tuple[str, int, int]], data, fields: tuple[str, ...],
                          min_fields: int | None = None) -> np.ndarray:
    """Inverse of table_to_msg_fields, validated: returns a (rows, cols) view with
    min_fields <= cols <= len(fields) (default: exactly len(fields)).

    Raises ValueError on a wrong layout, a size mismatch or non-finite values."""
    k = len(fields)
    lo = k if min_fields is None else int(min_fields)
    buf = np.frombuffer(data, dtype=np.float64) if not isinstance(data, np.ndarray) else \
        np.asarray(data, dtype=np.float64)
    if len(dims) == 2:
        rows, cols = int(dims[0][1]), int(dims[1][1])
    elif len(dims) == 0 and buf.size % k == 0:
        rows, cols = buf.size // k, k
    else:
        raise ValueError(f"expected a [rows, {k}] layout, got {len(dims)} dims")
    if not lo <= cols <= k:
        want = f"{k}" if lo == k else f"{lo} to {k}"
        raise ValueError(f"expected {want} fields {fields}, got {cols}")
    if buf.size != rows * cols:
        raise ValueError(f"layout says {rows}x{cols} = {rows * cols} values, data has {buf.size}")
    t = buf.reshape(rows, cols)
    if not np.all(np.isfinite(t)):
        raise ValueError("batch table has NaN or infinite values")
    if rows and (np.any(t[:, 0] < 0) or np.any(t[:, 0] != np.floor(t[:, 0]))):
        raise ValueError("episode ids must be non-negative integers")
    return t


def to_msg(msg_type, table: np.ndarray):
    """Build a Float64MultiArray (pass the class, e.g. std_msgs.msg.Float64MultiArray)."""
    from std_msgs.msg import MultiArrayDimension  # local: keep the module ROS-free to import
    dims, data = table_to_msg_fields(table)
    m = msg_type()
    m.layout.dim = [MultiArrayDimension(label=lb, size=s, stride=st) for lb, s, st in dims]
    m.data = data
    return m


def from_msg(msg, fields: tuple[str, ...], min_fields: int | None = None) -> np.ndarray:
    """Validated (rows, cols) table of a Float64MultiArray (see table_from_msg_fields)."""
    dims = [(d.label, d.size, d.stride) for d in msg.layout.dim]
    return table_from_msg_fields(dims, msg.data, fields, min_fields)
