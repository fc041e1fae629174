"""CEPS with its evaluation workers on two hosts: network namespaces made by the test
(tests/netns.py: a veth cable per host to a bridge, a private subnet that exists only inside
them, each host its own /dev/shm: Fast DDS uses shared memory within a host and UDPv4
between hosts, discovery over the subnet and ROS_STATIC_PEERS), each worker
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
    # (UDPv4 through the bridge: the namespaces share no network and no /dev/shm)
    need = os.path.getsize(population) + SEARCH['T'] * 8 * two['D']
    for h in ('h1', 'h2'):
        rx = after[h]['rx_bytes'] - before[h]['rx_bytes']
        tx = after[h]['tx_bytes'] - before[h]['tx_bytes']
        assert rx > need and tx > 0, (h, rx, tx, need)
    # and within a host its sim and policy share memory: segments in that host's /dev/shm
    for h in ('h1', 'h2'):
        assert any(f.name.startswith('fastrtps_') for f in lab.shm_dir[h].iterdir()), h
    # named workers are the run's workers, also when an earlier run had more (and the
    # population, unchanged, is not sent again)
    one = cl.search(dict(T=1, N=2, M=2, H=20, eval_mean=False), ['/w0'])
    assert one['workers_used'] == ['/w0']
    logs_text = '\n'.join(p.read_text(errors='replace') for p in logs.glob('*xcsf_policy.log'))
    assert logs_text.count('population from /ceps/population') == 2


def test_a_worker_without_the_file_gets_the_population_from_the_ceps_node(start_node, tmp_path):
    """population_topic: the policy installs the file the ceps node publishes when a run
    starts (here refused for want of a sim: the population still goes out); bytes that are
    no population file are rejected and counted, and the node keeps the last good one."""
    from std_msgs.msg import UInt8MultiArray
    from ceps_node.workers import LATCHED, POPULATION_TOPIC
    from tests.support import wait_for
    population = tiny_population(tmp_path / 'pop.npz')
    pol = start_node('xcsf_policy_node', 'xcsf_policy', '--ros-args', '-r', '__ns:=/w9',
                     '-p', 'use_generation:=true', '-p', f'population_topic:={POPULATION_TOPIC}')
    start_node('ceps_node', 'ceps', '--ros-args', '-p', f'population_file:={population}',
               '-p', 'workers:=[/w9]')
    drv = SystemDriver('population_topic_client')
    try:
        assert drv.trigger('/w9/xcsf_policy/info', 60)['population'] is None
        with pytest.raises(Exception, match='no worker'):
            drv.trigger('/ceps/start', 60, idempotent=False)
        info = {}

        def installed():
            info.update(drv.trigger('/w9/xcsf_policy/info'))
            return info['population'] is not None
        assert drv.spin_until(installed, 30.0, 'the population on /w9', period=0.5)
        from xcsf_policy_node import population_file
        model = population_file.load(population)
        assert info['population']['size'] == model.pop.size
        pub = drv.node.create_publisher(UInt8MultiArray, POPULATION_TOPIC, LATCHED)
        drv.spin_until(lambda: pub.get_subscription_count() > 0, 20.0, 'the policy')
        import array
        pub.publish(UInt8MultiArray(data=array.array('B', b'not a population file')))
        assert drv.spin_until(lambda: drv.trigger('/w9/xcsf_policy/info')['file_errors'] == 1,
                              20.0, 'the rejection', period=0.5)
        assert drv.trigger('/w9/xcsf_policy/info')['population']['size'] == model.pop.size
        assert pol.alive() and 'population rejected' in pol.output()
    finally:
        drv.close()


def test_remote_workers_setting_is_checked():
    from ceps_node.experiment_config import load_config
    from tests.support import ROOT
    cfg = load_config(ROOT / 'ros_ws' / 'config' / 'default.yaml',
                      overrides=['experiment.remote_workers=[/w5, w6]'])
    assert list(cfg.experiment.remote_workers) == ['/w5', 'w6']
    for bad in ('[/w0]', '[""]', '5'):
        with pytest.raises(ValueError, match='remote_workers'):
            load_config(ROOT / 'ros_ws' / 'config' / 'default.yaml',
                        overrides=[f'experiment.remote_workers={bad}'])


def test_a_bad_population_topic_is_refused_and_the_node_runs():
    import rclpy
    from rclpy.parameter import Parameter
    from xcsf_policy_node.node import XCSFPolicyNode
    rclpy.init()
    try:
        node = XCSFPolicyNode(parameter_overrides=[Parameter('population_topic',
                                                             value='not a topic!')])
        assert node.count['rejected_params'] == 1 and node.model is None
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
