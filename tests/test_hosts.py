"""CEPS with its evaluation workers on two hosts: network namespaces made by the test
(tests/netns.py: a veth cable per host to a bridge, a private subnet that exists only inside
them, Fast DDS on UDPv4 only, discovery over the subnet and ROS_STATIC_PEERS), each worker
host pinned to its own core; the workers get the population over /ceps/population, not from
a file. The search must give the one-host result bit for bit. Needs root and `ip netns`:
skipped with the reason elsewhere."""
from __future__ import annotations

import os

import numpy as np
import pytest

from ceps_node.driver import SystemDriver
from ceps_node.search_client import run_search
from tests import netns
from tests.support import tiny_population

SEARCH = dict(T=2, N=4, M=6, H=150, seed=3)
WORKERS = ['/w0', '/w1']


@pytest.fixture
def lab(request):
    why = netns.unavailable()
    if why:
        pytest.skip(f'multi-host test needs network namespaces: {why}')
    lab = netns.NetnsLab(['c', 'h1', 'h2'])
    request.addfinalizer(lab.close)   # processes and namespaces go, pass or fail
    return lab.up()


def worker_cores() -> list[str]:
    cores = sorted(os.sched_getaffinity(0))
    return [str(cores[0]), str(cores[1 % len(cores)])]


def one_host(start_node, population: str, out) -> dict:
    """The same search with both workers on this host (root namespace, the default profile)."""
    procs = []
    for ns in WORKERS:
        procs += [start_node('arm_sim_node', 'arm_sim', '--ros-args', '-r', f'__ns:={ns}',
                             '-p', 'mode:=lockstep'),
                  start_node('xcsf_policy_node', 'xcsf_policy', '--ros-args', '-r', f'__ns:={ns}',
                             '-p', 'use_generation:=true', '-p', f'population_file:={population}')]
    procs.append(start_node('ceps_node', 'ceps', '--ros-args', '-p',
                            f'population_file:={population}'))
    drv = SystemDriver('one_host_client')
    try:
        s = run_search(drv, {**SEARCH, 'output_dir': str(out), 'resume': False}, WORKERS, 300.0)
    finally:
        drv.close()
        for p in procs:
            p.stop()
    return s


def arrays(path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def test_workers_on_two_hosts_give_the_one_host_result(lab, start_node, tmp_path):
    population = tiny_population(tmp_path / 'pop.npz')
    ref = one_host(start_node, population, tmp_path / 'one')

    logs = tmp_path / 'logs'
    logs.mkdir()
    cl = netns.HostCluster(lab, population, logs)
    c1, c2 = worker_cores()
    cl.add_worker('h1', '/w0', c1)
    cl.add_worker('h2', '/w1', c2)
    cl.wait_for(WORKERS)
    lab.link('h2', False)      # h2's cable out: a new participant on c must not find h2
    seen = lab.graph('c', {f'{ns}/{n}' for ns in WORKERS for n in ('arm_sim', 'xcsf_policy')},
                     timeout=6.0)
    assert '/w0/arm_sim' in seen and not any(n.startswith('/w1/') for n in seen), \
        f"with h2's cable out the ceps host still sees {sorted(seen)}"
    lab.link('h2', True)
    cl.wait_for(WORKERS)

    before = {h: lab.traffic(h) for h in ('h1', 'h2')}
    two = cl.search({**SEARCH, 'output_dir': str(tmp_path / 'two'), 'resume': False}, WORKERS)
    after = {h: lab.traffic(h) for h in ('h1', 'h2')}

    assert sorted(two['workers_used']) == WORKERS
    for key in ('best_J', 'best_iteration', 'curve', 'episodes', 'D'):
        assert two[key] == ref[key], key
    a, b = arrays(tmp_path / 'one' / 'population_ceps.npz'), \
        arrays(tmp_path / 'two' / 'population_ceps.npz')
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].tobytes() == b[k].tobytes(), k
    # every worker host received the population file and each generation over its cable
    # (UDPv4 through the bridge: the namespaces share no network, and the UDP profile no
    # shared memory)
    need = os.path.getsize(population) + SEARCH['T'] * 8 * two['D']
    for h in ('h1', 'h2'):
        rx = after[h]['rx_bytes'] - before[h]['rx_bytes']
        tx = after[h]['tx_bytes'] - before[h]['tx_bytes']
        assert rx > need and tx > 0, (h, rx, tx, need)
    logs_text = '\n'.join(p.read_text(errors='replace') for p in logs.glob('*xcsf_policy.log'))
    assert logs_text.count('population from /ceps/population') == 2
