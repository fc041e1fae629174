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


@pytest.fixture
def start_node(tmp_path):
    """start_node(pkg, exe, *ros_args) -> NodeProcess; every process is stopped at teardown."""
    started: list[NodeProcess] = []

    def _start(pkg: str, exe: str, *args: str) -> NodeProcess:
        p = NodeProcess(pkg, exe, *args, log=tmp_path / f'{exe}-{len(started)}.log')
        started.append(p)
        return p

    yield _start
    for p in reversed(started):
        p.stop()
