"""A fixed-rate loop in its own thread, scheduled on the monotonic clock (ROS-free).

Step k is due at t0 + k / rate. The loop sleeps until the due time and calls `step()`;
the lateness (start - due) of every step goes to a LatencyStats window. A step that
starts more than one period late is counted as missed (its slot passed without a step);
the loop catches up (sim time keeps pace with wall time) unless it is more than
`max_catchup` periods behind, where it drops the backlog and re-anchors the schedule.
Using a dedicated thread rather than an rclpy timer keeps the executor's callbacks
(commands, services) from delaying the plant. With `priority` > 0 the thread asks for
SCHED_FIFO at that priority (Linux; needs CAP_SYS_NICE or root, else it stays at normal
priority and `priority_error` says why): on a loaded machine this is what keeps the
lateness under a millisecond.
"""
from __future__ import annotations

import os
import threading
import time
from typing import Callable

from .sim_core import LatencyStats


def set_fifo_priority(priority: int) -> str | None:
    """The calling thread to SCHED_FIFO at `priority` (1-99), or back to normal scheduling
    (0). Returns why the OS refused (then nothing changed), else None."""
    priority = int(priority)
    try:
        if priority > 0:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        else:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError) as e:   # not permitted / not Linux
        return f"SCHED_FIFO {priority} refused: {e}" if priority > 0 else str(e)
    return None


def normal_scheduling() -> None:
    """The calling thread back to normal scheduling (for worker threads, which inherit the
    SCHED_FIFO policy of the thread that started them: heavy work must not run there)."""
    set_fifo_priority(0)


class RealtimeLoop:
    """Calls step() at rate_hz [Hz] in a daemon thread; pause()/resume()/stop().

    An exception from step() goes to on_error(e), which returns True to end the loop."""

    def __init__(self, step: Callable[[], None], rate_hz: float = 500.0,
                 stats: LatencyStats | None = None, max_catchup: int = 50,
                 on_error: Callable[[BaseException], bool] | None = None, priority: int = 0):
        self._step, self.rate_hz = step, float(rate_hz)
        self.stats = stats if stats is not None else LatencyStats()
        self.max_catchup = max_catchup
        self._on_error = on_error
        self._stop = threading.Event()
        self._running = threading.Event()
        self._running.set()
        self._resync = True
        self._thread: threading.Thread | None = None
        self.steps = 0
        self.dropped = 0
        self.priority = int(priority)
        self.priority_error: str | None = None

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def running(self) -> bool:
        return self._running.is_set()

    def start(self) -> None:
        if self.alive:
            return
        self._stop.clear()
        self._resync = True
        self._thread = threading.Thread(target=self._run, name='arm_sim_realtime', daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        self._running.set()   # wake a paused loop so it can exit
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def pause(self) -> None:
        self._running.clear()

    def resume(self) -> None:
        self._resync = True
        self._running.set()

    def set_rate(self, rate_hz: float) -> None:
        self.rate_hz = float(rate_hz)
        self._resync = True

    def _set_priority(self) -> None:
        if self.priority > 0:   # refused (not permitted / not Linux): normal priority
            self.priority_error = set_fifo_priority(self.priority)

    def _run(self) -> None:
        self._set_priority()
        due = period = 0.0
        while not self._stop.is_set():
            if not self._running.is_set():
                self._running.wait()
                continue
            if self._resync:
                self._resync = False
                period = 1.0 / self.rate_hz
                due = time.monotonic() + period
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
                if self._stop.is_set() or not self._running.is_set() or self._resync:
                    continue
            late = time.monotonic() - due
            if late > self.max_catchup * period:   # hopelessly behind: drop the backlog
                n = int(late / period)
                self.dropped += n
                self.stats.missed += n
                due += n * period
                late -= n * period
            self.stats.add(late)
            if late > period:
                self.stats.missed += 1
            try:
                self._step()
            except Exception as e:  # report through the owner; it says whether to stop
                if self._on_error is None or self._on_error(e):
                    break
            self.steps += 1
            due += period
