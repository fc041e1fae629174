"""Share bookkeeping of one iteration across workers (ROS-free, thread-safe).

The request table of an iteration (E rows: episode id, noise seed, q*) is split into
shares; a worker holds at most one share at a time (its sim plays it as one batch). A
worker that fails (dies, or does not answer within `timeout_s` of the send) gets its
unanswered rows put back; the next idle worker takes them. Results are keyed by episode
id, and an episode's result does not depend on who played it (noise keys come from the
noise seed and the id), so re-queuing never changes the outcome; a late answer of a
failed worker for a row still missing is accepted (it is the same value). A worker may
join mid-iteration (`join`: a restarted one, or a new one): it takes orphaned rows. With no
live worker left the rows wait (`live` is empty); the evaluator decides how long.

Recorded episodes. A worker can be expected to answer rows without being sent them
(`expect`: the policy node answers a recorded generation from the episodes it kept); they
count as its share, failing or timing out as one does, and `release` puts back the ones
its answer did not cover, to be played. Such a share teaches TrialCosts nothing.

Balance. The initial split is contiguous (the rows come sorted by target) and, given
per-row weights (seconds, `TrialCosts`: what each target's rows cost in the last
iteration), cut at equal weight sums instead of equal row counts: a costly region of
the targets, or a slow host, gets fewer rows, and the workers finish together.
"""
from __future__ import annotations

import threading
import time
from typing import Callable

import numpy as np


class AllWorkersFailed(RuntimeError):
    """No live worker is left while episodes are still unplayed (raised by the evaluator
    once that has lasted its no-worker timeout)."""


def balanced_owner(weights: np.ndarray, k: int) -> np.ndarray:
    """Part (E,) in 0..k-1 of each row: k contiguous runs of rows with about equal sums of
    weights (E,) > 0 (a row goes to the part its weight's midpoint falls in)."""
    w = np.asarray(weights, dtype=np.float64)
    mid = np.cumsum(w) - 0.5 * w
    return np.minimum((mid * (k / w.sum())).astype(np.int64), k - 1)


class TrialCosts:
    """Seconds per row of each target j (M,), learned from the wall time of the shares the
    workers played (a share of R rows in s seconds: s / R for each of its targets), for the
    next iteration's split (`weights`). A host's speed is part of what it measures, so a
    slower host's region gets fewer rows next time; the split converges to equal times."""

    def __init__(self, M: int):
        self.cost = np.full(int(M), np.nan)

    def weights(self, ids: np.ndarray) -> np.ndarray | None:
        """Weights (E,) of the rows with episode ids (E,), or None until every target of
        them has a measured cost."""
        w = self.cost[np.asarray(ids, dtype=np.int64) % self.cost.size]
        return w if w.size and np.all(np.isfinite(w) & (w > 0)) else None

    def update(self, ids: np.ndarray, seconds: float) -> None:
        """A share with episode ids (R,) was played in `seconds`."""
        ids = np.asarray(ids, dtype=np.int64)
        if ids.size and seconds > 0:
            self.cost[np.unique(ids % self.cost.size)] = seconds / ids.size


class Dispatcher:
    """Rows (E, 4) of one iteration -> shares for workers -> results (E, 5) by episode id.

    weights (E,) > 0, optional: the initial split's cut at equal weight sums (see Balance
    above); without them, at equal row counts."""

    def __init__(self, rows: np.ndarray, workers: list[str], timeout_s: float,
                 clock: Callable[[], float] = time.monotonic,
                 weights: np.ndarray | None = None):
        self.rows = np.asarray(rows, dtype=np.float64)
        self.ids = self.rows[:, 0].astype(np.int64)
        self._pos = {int(e): k for k, e in enumerate(self.ids)}
        if len(self._pos) != len(self.ids):
            raise ValueError("episode ids of a request table must be unique")
        self.timeout_s, self.clock = float(timeout_s), clock
        self.results = np.full((len(self.rows), 5), np.nan)
        self.done = np.zeros(len(self.rows), dtype=bool)
        self.queued = np.ones(len(self.rows), dtype=bool)  # not held by any live worker
        self.live = list(dict.fromkeys(workers))
        if not self.live:
            raise ValueError("no worker to dispatch to")
        self.live_index = {w: k for k, w in enumerate(self.live)}
        self.owner = np.zeros(len(self.rows), dtype=np.int64)  # initial split; -1: anyone
        if weights is not None and len(self.rows):
            if np.shape(weights) != (len(self.rows),) or not np.all(np.asarray(weights) > 0):
                raise ValueError(f"weights must be {len(self.rows)} positive numbers")
            self.owner = balanced_owner(weights, len(self.live))
        else:
            for k, part in enumerate(np.array_split(np.arange(len(self.rows)), len(self.live))):
                self.owner[part] = k
        self.played: list[tuple[str, np.ndarray, float]] = []  # (worker, ids, seconds) of
        # the shares answered in full, for TrialCosts
        self.answered_by = np.full(len(self.rows), None, dtype=object)  # worker of each result
        self.expected: set[str] = set()   # workers whose held share is recorded episodes
        self.recalled = np.zeros(len(self.rows), dtype=bool)   # answered from records
        self.failed: dict[str, str] = {}
        self.held: dict[str, tuple[np.ndarray, float]] = {}  # worker -> (row positions, sent at)
        self.requeued = 0                 # rows put back in the queue (failures)
        self.requeued_shares = 0          # failures that put rows back
        self.joined: list[str] = []       # workers that joined mid-iteration
        self.timeouts: dict[str, int] = {}  # worker -> timed-out shares (retried)
        self.lock = threading.Lock()

    @property
    def finished(self) -> bool:
        return bool(self.done.all())

    def idle(self) -> list[str]:
        return [w for w in self.live if w not in self.held]

    def assign(self, ready: set[str] | None = None) -> list[tuple[str, np.ndarray]]:
        """Hand out shares to the idle (and ready) workers: first its own part of the even
        initial split, else an equal part of the orphaned rows (re-queued from failed
        workers). Returns [(worker, rows (R, 4))] to send."""
        out = []
        with self.lock:
            takers = [w for w in self.idle() if ready is None or w in ready]
            free = self.queued & ~self.done
            now = self.clock()
            hungry = []
            for w in takers:
                pos = np.flatnonzero(free & (self.owner == self.live_index[w]))
                if pos.size:
                    out.append((w, self._hand(w, pos, now)))
                else:
                    hungry.append(w)
            orphans = np.flatnonzero(free & (self.owner < 0))
            if orphans.size and hungry:
                hungry = hungry[:orphans.size]
                for w, pos in zip(hungry, np.array_split(orphans, len(hungry))):
                    out.append((w, self._hand(w, pos, now)))
        return out

    def _hand(self, w: str, pos: np.ndarray, now: float) -> np.ndarray:
        self.queued[pos] = False
        self.held[w] = (pos, now)
        return self.rows[pos]

    def expect(self, worker: str, ids: np.ndarray) -> int:
        """Hold the rows of episode ids (those still free) for a live, idle worker that
        answers them without being sent them (recorded episodes). Returns their number."""
        with self.lock:
            if worker not in self.live or worker in self.held:
                return 0
            pos = np.array([self._pos[int(e)] for e in ids if int(e) in self._pos], np.int64)
            pos = pos[self.queued[pos] & ~self.done[pos]]
            if pos.size:
                self._hand(worker, pos, self.clock())
                self.expected.add(worker)
            return int(pos.size)

    def release(self, worker: str) -> int:
        """A worker answered what it could of its expected rows: the rest go back to the
        queue (its own part stays its own). Returns their number."""
        with self.lock:
            return self._unhold(worker) if worker in self.expected else 0

    def _unhold(self, worker: str) -> int:
        """Its held share's unanswered rows back in the queue (its own part stays its own);
        the lock held. Returns their number."""
        pos, _ = self.held.pop(worker, (np.zeros(0, dtype=np.int64), 0.0))
        back = pos[~self.done[pos]]
        self.queued[back] = True
        self.expected.discard(worker)
        return int(back.size)

    def on_result(self, worker: str, table: np.ndarray) -> int:
        """Record result rows (R, 5) from a worker; returns how many were new."""
        with self.lock:
            pos = np.array([self._pos.get(int(e), -1) for e in table[:, 0]], dtype=np.int64)
            ok = pos >= 0
            fresh = ok.copy()
            fresh[ok] = ~self.done[pos[ok]]
            self.results[pos[fresh]] = table[fresh]
            self.done[pos[fresh]] = True
            self.answered_by[pos[fresh]] = worker
            if worker in self.expected:
                self.recalled[pos[fresh]] = True
            if worker in self.held and self.done[self.held[worker][0]].all():
                held, sent = self.held.pop(worker)
                if worker in self.expected:
                    self.expected.discard(worker)
                else:
                    self.played.append((worker, self.ids[held], self.clock() - sent))
            return int(fresh.sum())

    def fail(self, worker: str, reason: str) -> int:
        """Take a worker out; its unanswered rows go back to the queue. Returns their number."""
        with self.lock:
            if worker not in self.live:
                return 0
            self.live.remove(worker)
            self.failed[worker] = reason
            self.expected.discard(worker)
            pos, _ = self.held.pop(worker, (np.zeros(0, dtype=np.int64), 0.0))
            back = np.union1d(pos[~self.done[pos]], np.flatnonzero(
                (self.owner == self.live_index[worker]) & ~self.done))
            self.queued[back] = True
            self.owner[back] = -1
            self.requeued += int(back.size)
            self.requeued_shares += int(back.size > 0)
            return int(back.size)

    def join(self, worker: str) -> bool:
        """Take a worker in mid-iteration (a failed one restarted, or a new one): it owns no
        part of the split and takes orphaned rows when idle. False if already live."""
        with self.lock:
            if worker in self.live:
                return False
            self.failed.pop(worker, None)
            self.live.append(worker)
            self.live_index[worker] = max(self.live_index.values(), default=-1) + 1
            self.joined.append(worker)
            return True

    def unplayed(self) -> int:
        return int((~self.done).sum())

    def retry(self, worker: str) -> int:
        """A live worker's share timed out: put its unanswered rows back in its own part of
        the queue (it is handed them again when idle) and count the timeout. Returns the
        number of rows."""
        with self.lock:
            self.timeouts[worker] = self.timeouts.get(worker, 0) + 1
            return self._unhold(worker)

    def overdue(self) -> list[str]:
        """Workers whose share has been out longer than timeout_s."""
        now = self.clock()
        with self.lock:
            return [w for w, (_, t) in self.held.items() if now - t > self.timeout_s]

    def table(self) -> np.ndarray:
        """All result rows (E, 5) in request order; raises unless finished."""
        if not self.finished:
            raise RuntimeError(f"{int((~self.done).sum())} episodes have no result yet")
        return self.results
