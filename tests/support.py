"""Helpers for tests that start node processes and wait on ROS graph events."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor

from ceps_node.driver import first_answer

ROOT = Path(__file__).resolve().parent.parent


def executable(pkg: str, exe: str) -> Path:
    """The console script colcon installed for `ros2 run pkg exe`."""
    path = ROOT / 'ros_ws' / 'install' / pkg / 'lib' / pkg / exe
    if not path.exists():
        pytest.fail(f"{path} missing: run 'make setup'")
    return path


def fifo_threads(pgid: int) -> list[str]:
    """Names of the SCHED_FIFO threads of every process in process group pgid (Linux)."""
    out = []
    for d in filter(str.isdigit, os.listdir('/proc')):
        try:
            if int(Path(f'/proc/{d}/stat').read_text().rsplit(')', 1)[1].split()[2]) != pgid:
                continue
            for t in os.listdir(f'/proc/{d}/task'):
                if os.sched_getscheduler(int(t)) == os.SCHED_FIFO:
                    out.append(Path(f'/proc/{d}/task/{t}/comm').read_text().strip())
        except (OSError, IndexError, ValueError):   # the process or thread has gone
            continue
    return out


class NodeProcess:
    """A node started as its own process (own process group), stopped with SIGINT."""

    def __init__(self, pkg: str, exe: str, *args: str, log: Path, env: dict | None = None):
        """`env` is added to the node's environment."""
        self.log_path = log
        self._log = open(log, 'wb')
        self.proc = subprocess.Popen([str(executable(pkg, exe)), *args], stdout=self._log,
                                     stderr=subprocess.STDOUT, start_new_session=True,
                                     env={**os.environ, **(env or {})})

    @classmethod
    def script(cls, path: Path, *args: str, log: Path, env: dict | None = None
               ) -> 'NodeProcess':
        """A Python script of the tests run as its own process (a user's publisher), with
        `env` added to the environment."""
        self = cls.__new__(cls)
        self.log_path, self._log = log, open(log, 'wb')
        self.proc = subprocess.Popen([sys.executable, str(path), *args], stdout=self._log,
                                     stderr=subprocess.STDOUT, start_new_session=True,
                                     env={**os.environ, **(env or {})})
        return self

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors='replace')

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout: float = 10.0) -> int:
        if self.alive():
            try:
                os.killpg(self.proc.pid, signal.SIGINT)
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
            except ProcessLookupError:
                pass
        self._log.close()
        return self.proc.returncode

    def kill(self) -> None:
        """Hard kill (SIGKILL to the group), for fault-injection tests."""
        if self.alive():
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(5)


def tiny_population(path) -> str:
    """A small trained XCSF population (40 classifiers) on a smooth synthetic mapping."""
    import numpy as np
    from xcsf_policy_node import population_file
    from xcsf_policy_node.config import XCSFConfig
    from xcsf_policy_node.xcsf import XCSF
    rng = np.random.default_rng(0)
    Z = rng.uniform(-1, 1, (2000, 6))
    Y = np.clip(0.5 + 0.3 * np.tanh(Z - Z[:, [2, 3, 0, 1, 4, 5]]), 0, 1)
    model = XCSF(6, 6, XCSFConfig(max_size=40)).fit(Z, Y, iterations=3000, rng=1)
    return str(population_file.save(model, path))


def wait_for(predicate, timeout: float = 10.0, period: float = 0.02, spin=None) -> bool:
    """Poll predicate() (spinning `spin(period)` if given) until true or timeout."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        if spin is not None:
            spin(period)
        else:
            time.sleep(period)
    return bool(predicate())


def call_service(cli, req=None, timeout: float = 20.0, spin=None, ready_timeout: float = 20.0,
                 idempotent: bool = True):
    """Call a service from a test and return the response, by the experiment driver's rule
    (ceps_node.driver.first_answer): an idempotent request that gets no answer is sent
    again, since right after discovery Fast DDS can drop a response (ros2/rmw_fastrtps#842)
    and one lost answer must not fail a test (a job that must not start twice:
    idempotent=False). `spin(period)` spins the caller's executor (None: an executor spins
    in another thread)."""
    assert cli.wait_for_service(timeout_sec=ready_timeout), f"{cli.srv_name} not available"
    req = req if req is not None else cli.srv_type.Request()
    return first_answer(cli, req, timeout, idempotent,
                        lambda done, t: wait_for(done, t, period=0.02 if spin else 0.002,
                                                 spin=spin)).result()


class SpunContext:
    """An rclpy context of its own (its own DDS participant) whose executor spins in a
    background thread; nodes added with add() are destroyed by close().

    A SingleThreadedExecutor, as the nodes' own main()s spin: rclpy's MultiThreadedExecutor
    wakes again at once while a ready message waits for a worker thread to take it, and that
    busy loop holds the GIL from the worker for Python's 5 ms switch interval each time (a
    lock-step episode of sim + qops took ~20 s there, 0.2 s here)."""

    def __init__(self):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.nodes: list = []
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.ex.spin()
        except Exception:   # shutdown races end the thread
            pass

    def add(self, node):
        self.nodes.append(node)
        self.ex.add_node(node)
        return node

    @staticmethod
    def until(pred, timeout: float = 10.0) -> bool:
        return wait_for(pred, timeout)

    def close(self) -> None:
        for n in reversed(self.nodes):
            self.ex.remove_node(n)
            n.destroy_node()
        self.ex.shutdown(timeout_sec=2.0)
        rclpy.try_shutdown(context=self.ctx)
        self.thread.join(5.0)
