"""Closed-loop episodes as a policy answered them (ROS-free): `EpisodeRecorder` collects the
rows (episode id, t, state, activations) and hands finished episodes over as `Recorded`, the
input of the policy gradient's backward pass."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from arm_sim_node.plant import DEFAULT, ArmParams, batch_step_inplace, forward_kinematics


@dataclass
class Recorded:
    """Episodes as played: rows (q*, x_t) for t = 0 .. T_e - 1 in episode-major order.

    states (R, 6); off (E+1,) row offsets (episode e's rows off[e]:off[e+1], its T_e =
    off[e+1] - off[e] >= 1); final_x (E, 4) the plant state after the last step; keys (E,)
    uint64 noise keys."""

    states: np.ndarray
    off: np.ndarray
    final_x: np.ndarray
    keys: np.ndarray

    @classmethod
    def from_arrays(cls, S: np.ndarray, steps: np.ndarray, keys: np.ndarray) -> 'Recorded':
        """From run_episodes(record=True): states (E, H+1, 6) (NaN after the end), steps (E,)."""
        steps = np.asarray(steps, np.int64)
        rows = np.concatenate([S[e, :steps[e]] for e in range(len(steps))])
        final = np.stack([S[e, steps[e], 2:] for e in range(len(steps))])
        return cls(rows, np.r_[0, np.cumsum(steps)], final, np.asarray(keys, np.uint64))

    @property
    def episodes(self) -> int:
        return len(self.off) - 1


def final_states(last: np.ndarray, u: np.ndarray, keys: np.ndarray, t: np.ndarray,
                 noise_std: float, params: ArmParams = DEFAULT) -> np.ndarray:
    """The plant states after the last step, (E, 4), from the last recorded rows
    (q*, x) (E, 6), the activations applied there (E, 6) and the step indices (E,)."""
    x = np.ascontiguousarray(last[:, 2:], dtype=np.float64).copy()
    tgt = np.ascontiguousarray(forward_kinematics(last[:, :2], params))
    E = len(x)
    batch_step_inplace(x, np.ascontiguousarray(u, float), np.asarray(keys, np.uint64),
                       np.asarray(t, np.int64), tgt, params.as_vector(), float(noise_std),
                       np.empty(E), np.empty(E))
    return x


class EpisodeRecorder:
    """Collects the rows a policy answered (episode id, t, state (q*, x), activations) until
    the episodes end, then hands them over as `Recorded` (the policy node's and the
    in-process evaluator's one record of play). A row seen twice (a repeated state message)
    counts once."""

    def __init__(self):
        self._parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

    def add(self, ids: np.ndarray, t: np.ndarray, states: np.ndarray, u: np.ndarray) -> None:
        """Rows answered: ids (A,), steps t (A,), states (A, 6), activations u (A, 6)."""
        self._parts.append((np.asarray(ids, np.int64).copy(), np.asarray(t, np.int64).copy(),
                            np.array(states, np.float64), np.array(u, np.float64)))

    def clear(self) -> None:
        self._parts.clear()

    @property
    def rows(self) -> int:
        return sum(len(p[0]) for p in self._parts)

    def take(self, ids: np.ndarray, keys: np.ndarray, noise_std: float,
             params: ArmParams = DEFAULT) -> Recorded:
        """The finished episodes ids (E,) (noise keys (E,)) as Recorded, in that order, and
        forget their rows. ValueError if an episode's steps 0 .. T-1 are not all there."""
        ids = np.asarray(ids, np.int64)
        if not self._parts:
            raise ValueError("no rows recorded")
        I, T, S, U = (np.concatenate(a) for a in zip(*self._parts))
        pos = {int(e): k for k, e in enumerate(ids)}
        rank = np.array([pos.get(int(e), -1) for e in I])
        mine = rank >= 0
        self._parts = [(I[~mine], T[~mine], S[~mine], U[~mine])] if (~mine).any() else []
        rank, T, S, U = rank[mine], T[mine], S[mine], U[mine]
        order = np.lexsort((T, rank))
        rank, T, S, U = rank[order], T[order], S[order], U[order]
        keep = np.r_[True, (np.diff(rank) != 0) | (np.diff(T) != 0)]   # duplicates
        rank, T, S, U = rank[keep], T[keep], S[keep], U[keep]
        steps = np.bincount(rank, minlength=len(ids))
        off = np.r_[0, np.cumsum(steps)].astype(np.int64)
        if np.any(steps == 0) or np.any(T != np.arange(len(T)) - np.repeat(off[:-1], steps)):
            raise ValueError("an episode's recorded steps are incomplete")
        last = off[1:] - 1
        final = final_states(S[last], U[last], keys, T[last], noise_std, params)
        return Recorded(S, off, final, np.asarray(keys, np.uint64))


class KeptGeneration:
    """The episodes one policy answered in a recorded generation (Generation.record): their
    rows, noise keys and result rows, kept until the recorded generation after it
    (Generation.recorded = k) asks for variant k's (`variant`), which are then differentiated
    without being played again."""

    def __init__(self):
        self.recorder = EpisodeRecorder()
        self.iteration: int | None = None
        self.M = 0
        self.keys: dict[int, int] = {}
        self.results: dict[int, np.ndarray] = {}

    def start(self, iteration: int | None, M: int = 0) -> None:
        """Forget what was kept; keep the episodes of generation `iteration` (None: none)."""
        self.recorder.clear()
        self.keys.clear()
        self.results.clear()
        self.iteration, self.M = iteration, int(M)

    def add_requests(self, rows: np.ndarray) -> None:
        """Batch request rows (batch_protocol.REQUEST_FIELDS): each episode's noise key."""
        from arm_sim_node.batch_protocol import request_keys
        self.keys.update(zip(np.asarray(rows[:, 0], np.int64).tolist(),
                             request_keys(rows).tolist()))

    def add_results(self, rows: np.ndarray) -> None:
        """Result rows (R, 5) (episode id first) of finished episodes."""
        for r in np.asarray(rows, np.float64):
            self.results[int(r[0])] = r.copy()

    def variant(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Variant k's finished episodes (a result and a noise key kept), by trial:
        (recorded ids k M + j (E,), noise keys (E,) uint64, result rows (E, 5) renumbered j)."""
        lo, hi = k * self.M, (k + 1) * self.M
        ids = np.array(sorted(e for e in self.results if lo <= e < hi and e in self.keys),
                       np.int64)
        keys = np.array([self.keys[int(e)] for e in ids], np.uint64)
        res = np.array([self.results[int(e)] for e in ids]).reshape(len(ids), 5)
        res[:, 0] -= lo
        return ids, keys, res
