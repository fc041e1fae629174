"""Test-session set-up shared by every test: isolated ROS discovery, node processes."""
from __future__ import annotations

import os

import pytest

from tests.support import NodeProcess

# One ROS domain per test session, discovery on this host only (DEVELOPERS.md).
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 200))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')


def pytest_sessionstart(session):
    """Every numba kernel compiled into the cache first, as an experiment does
    (ceps_node.experiment.warm_numba)."""
    from ceps_node.driver import DriverError
    from ceps_node.experiment import warm_numba
    try:
        warm_numba()
    except DriverError as e:
        raise pytest.UsageError(str(e)) from e


def pytest_sessionfinish(session, exitstatus):
    """The shared-memory files of the node processes the tests killed (SIGKILL leaves them
    in /dev/shm, ~75 MB a run) go; live participants' are kept (arm_sim_node.dds)."""
    from arm_sim_node.dds import clean_dead_segments
    clean_dead_segments()


LOG_TAIL_LINES = 25
"""Lines of each node process's log shown with a failed test."""


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """A failed test's report shows the last lines of its node processes' logs (the reason a
    worker failed, a resend, ...): CI keeps only the test output."""
    outcome = yield
    rep = outcome.get_result()
    procs = getattr(item, 'node_processes', None)
    if rep.failed and procs:
        tails = []
        for p in procs:
            lines = p.log_path.read_text(errors="replace").splitlines()[-LOG_TAIL_LINES:]
            tails.append(f"--- {p.log_path.name}\n" + '\n'.join(lines))
        rep.sections.append(('node process logs (last lines)', '\n'.join(tails)))


@pytest.fixture
def start_node(tmp_path, request):
    """start_node(pkg, exe, *ros_args) -> NodeProcess; every process is stopped at teardown.
    A failed test's report shows the end of each process's log."""
    started: list[NodeProcess] = []
    request.node.node_processes = started

    def _start(pkg: str, exe: str, *args: str) -> NodeProcess:
        p = NodeProcess(pkg, exe, *args, log=tmp_path / f'{exe}-{len(started)}.log')
        started.append(p)
        return p

    yield _start
    for p in reversed(started):
        p.stop()
