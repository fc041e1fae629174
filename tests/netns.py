"""Network namespaces as stand-in hosts for multi-host tests and benchmarks (Linux, root).

`NetnsLab(hosts)` makes one network namespace per host and a bridge namespace between
them: host k gets a veth pair, `eth0` in its namespace with the address 10.<a>.<b>.<k+1>/24
(a private test subnet that exists only inside these namespaces: the root namespace gets no
address and no route, so no traffic leaves them), the other end on a bridge in the bridge
namespace; `lo` is up in each, and the multicast range is routed to eth0 (for Fast DDS's
SUBNET discovery). Each host has its own shared memory, as a machine does: a directory of
the machine's /dev/shm (tmpfs) per host, bind-mounted on /dev/shm in the private mount
namespace of every process started there, so Fast DDS uses shared memory between the
processes of one host (its sim and policy) and UDPv4 over the cable between hosts, and two
hosts never meet in each other's segments. `popen(host, cmd, cores=...)` runs a command in
a host namespace, pinned with `taskset -c` (and as many numba / OpenMP threads as cores),
in its own process group. `close()` stops every process it started (SIGINT, then SIGKILL to
the group), deletes every namespace (their links go with them) and the hosts' shared-memory
directories; use the lab as a context manager or from a fixture finaliser.

Which DDS settings make the processes talk across the namespaces: `dds_env()` (the
project's profile, shared memory + UDPv4; `NetnsLab(..., shm=False)`: UDPv4 only, one copy
through the kernel also between the processes of a host; SUBNET discovery, the hosts'
addresses as ROS_STATIC_PEERS).
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

SHM_ROOT = '/dev/shm'
"""Where the hosts' shared-memory directories are made (a tmpfs: segments stay in memory)."""

_PROBE = """
import json, sys, time
import rclpy
from arm_sim_node.dds import use_project_profile
use_project_profile()
rclpy.init()
node = rclpy.create_node('netns_graph_probe')
want, timeout, linger = set(json.loads(sys.argv[1])), float(sys.argv[2]), float(sys.argv[3])
def names():
    return {(ns.rstrip('/') + '/' + n) for n, ns in node.get_node_names_and_namespaces()}
end = time.monotonic() + timeout
while not want <= names() and time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
end = time.monotonic() + linger
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
print(json.dumps(sorted(names() - {'/netns_graph_probe'})))
node.destroy_node()
rclpy.try_shutdown()
"""


def unavailable() -> str | None:
    """Why network namespaces cannot be made here (None: they can)."""
    if os.geteuid() != 0:
        return 'needs root (ip netns add)'
    if shutil.which('ip') is None:
        return "needs iproute2's ip (ip netns)"
    if shutil.which('taskset') is None:
        return 'needs taskset (util-linux)'
    probe = f'xaprobe{os.getpid() % 100000}'
    r = subprocess.run(['ip', 'netns', 'add', probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f'ip netns add failed: {r.stderr.strip()}'
    subprocess.run(['ip', 'netns', 'del', probe], capture_output=True)
    return None


def _cpu_list(cores: str) -> list[int]:
    """'0,2-3' -> [0, 2, 3] (taskset -c syntax)."""
    out: list[int] = []
    for part in cores.split(','):
        a, _, b = part.partition('-')
        out += list(range(int(a), int(b or a) + 1))
    return out


def _ip(*args: str) -> None:
    r = subprocess.run(['ip', *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")


class NetnsLab:
    """Host namespaces on one bridge (see the module docstring)."""

    def __init__(self, hosts: list[str], tag: str | None = None, shm: bool = True):
        tag = tag or f'{os.getpid() % 100000}'
        self.prefix = f'xa{tag}'
        self.shm = shm
        self.shm_dir = {h: Path(SHM_ROOT) / f'{self.prefix}{h}-shm' for h in hosts} if shm else {}
        self.hosts = list(hosts)
        n = os.getpid()
        self.subnet = f'10.{200 + n % 50}.{(n // 50) % 250}'
        self.addr = {h: f'{self.subnet}.{k + 1}' for k, h in enumerate(self.hosts)}
        self.ns = {h: f'{self.prefix}{h}' for h in self.hosts}
        self.bridge_ns = f'{self.prefix}br'
        self.made: list[str] = []
        self.procs: list[tuple[subprocess.Popen, object]] = []
        self.host_of: dict[int, str] = {}

    def up(self) -> 'NetnsLab':
        try:
            for d in self.shm_dir.values():
                d.mkdir(mode=0o1777, exist_ok=True)
            for ns in [self.bridge_ns, *self.ns.values()]:
                _ip('netns', 'add', ns)
                self.made.append(ns)
                _ip('-n', ns, 'link', 'set', 'lo', 'up')
            _ip('-n', self.bridge_ns, 'link', 'add', 'br0', 'type', 'bridge')
            _ip('-n', self.bridge_ns, 'link', 'set', 'br0', 'up')
            for k, h in enumerate(self.hosts):
                ns, port = self.ns[h], f'p{k}'
                _ip('-n', self.bridge_ns, 'link', 'add', port, 'type', 'veth',
                    'peer', 'name', 'eth0', 'netns', ns)
                _ip('-n', self.bridge_ns, 'link', 'set', port, 'master', 'br0')
                _ip('-n', self.bridge_ns, 'link', 'set', port, 'up')
                _ip('-n', ns, 'addr', 'add', f'{self.addr[h]}/24', 'dev', 'eth0')
                _ip('-n', ns, 'link', 'set', 'eth0', 'up')
                _ip('-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', 'eth0')
        except Exception:
            self.close()
            raise
        return self

    def dds_env(self, base: dict | None = None) -> dict:
        """Environment of a node on these hosts: the project's Fast DDS profile (shared memory
        within a host, UDPv4 between hosts; UDPv4 only without `shm`), discovery over the
        subnet, every host address a static peer."""
        env = dict(os.environ if base is None else base)
        for k in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE',
                  'FASTDDS_BUILTIN_TRANSPORTS', 'XCSF_ARM_DDS_PROFILE'):
            env.pop(k, None)
        if not self.shm:
            env['XCSF_ARM_DDS_PROFILE'] = 'udp'
        env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET',
                   ROS_STATIC_PEERS=';'.join(self.addr.values()), OPENBLAS_NUM_THREADS='1')
        return env

    def host_cmd(self, host: str, cmd: list, cores: str | None = None) -> list[str]:
        """cmd as run in host: its network namespace, its own /dev/shm, pinned to `cores`."""
        pre = ['ip', 'netns', 'exec', self.ns[host]]
        if self.shm:   # ip netns exec gives the process a mount namespace of its own
            pre += ['sh', '-c', 'mount --bind "$0" /dev/shm && exec "$@"', str(self.shm_dir[host])]
        return pre + (['taskset', '-c', cores] if cores else []) + [str(c) for c in cmd]

    def popen(self, host: str, cmd: list[str], log: Path, cores: str | None = None,
              env: dict | None = None) -> subprocess.Popen:
        """Start cmd in host (see host_cmd: pinned to `cores`, e.g. '0' or '0,1'), own group."""
        env = self.dds_env() if env is None else dict(env)
        if cores:   # as many numba / OpenMP threads as the host has cores (numba counts the
            n = str(len(_cpu_list(cores)))   # machine's, not the affinity's)
            env.update(NUMBA_NUM_THREADS=n, OMP_NUM_THREADS=n)
        f = open(log, 'wb')
        p = subprocess.Popen(self.host_cmd(host, cmd, cores), stdout=f, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, start_new_session=True, env=env)
        self.procs.append((p, f))
        self.host_of[p.pid] = host
        return p

    def cpu_seconds(self, host: str) -> float:
        """CPU time (user + system, all threads) used so far by the live processes started
        in host: beside wall time it tells a starved core from a slow program."""
        tick, total = os.sysconf('SC_CLK_TCK'), 0.0
        for p, _ in self.procs:
            if self.host_of.get(p.pid) == host and p.poll() is None:
                try:
                    fields = Path(f'/proc/{p.pid}/stat').read_text().rsplit(')', 1)[1].split()
                    total += (int(fields[11]) + int(fields[12])) / tick
                except (OSError, IndexError, ValueError):
                    pass
        return total

    def stop(self, p: subprocess.Popen, grace_s: float = 10.0) -> None:
        """SIGINT to p's group, SIGKILL after grace_s."""
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGINT)
                p.wait(grace_s)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)
            except ProcessLookupError:
                pass

    def start_pair(self, host: str, ns: str, log_dir: Path, cores: str | None = None) -> list:
        """One evaluation worker in `host`: arm_sim (lockstep) + xcsf_policy (use_generation)
        under namespace ns, the population from /ceps/population (no file of the ceps host)."""
        from tests.support import executable
        tag = ns.strip('/')
        return [self.popen(host, [executable('arm_sim_node', 'arm_sim'), '--ros-args',
                                  '-r', f'__ns:={ns}', '-p', 'mode:=lockstep'],
                           Path(log_dir) / f'{host}-{tag}-arm_sim.log', cores),
                self.popen(host, [executable('xcsf_policy_node', 'xcsf_policy'), '--ros-args',
                                  '-r', f'__ns:={ns}', '-p', 'use_generation:=true',
                                  '-p', 'population_topic:=/ceps/population'],
                           Path(log_dir) / f'{host}-{tag}-xcsf_policy.log', cores)]

    def graph(self, host: str, want: set[str], timeout: float = 30.0,
              linger: float = 0.0) -> set[str]:
        """Fully qualified node names that a participant in `host` sees: it waits until it
        sees every name in `want` (or `timeout` s), then `linger` s more."""
        out = subprocess.run(self.host_cmd(host, [sys.executable, '-c', _PROBE,
                                                  json.dumps(sorted(want)), str(timeout), str(linger)]),
                             capture_output=True, text=True, env=self.dds_env(),
                             timeout=timeout + linger + 60)
        if out.returncode != 0:
            raise RuntimeError(f"graph probe in {host} failed: {out.stderr[-2000:]}")
        return set(json.loads(out.stdout.strip().splitlines()[-1]))

    def link(self, host: str, up: bool) -> None:
        """Put host's cable in or pull it out (its bridge port up / down)."""
        _ip('-n', self.bridge_ns, 'link', 'set', f'p{self.hosts.index(host)}',
            'up' if up else 'down')

    def traffic(self, host: str) -> dict:
        """Bytes and packets through host's eth0 so far (its cable: every byte between it and
        the other hosts)."""
        out = subprocess.run(['ip', '-n', self.ns[host], '-s', '-j', 'link', 'show', 'eth0'],
                             capture_output=True, text=True, check=True).stdout
        st = json.loads(out)[0]['stats64']
        return {'rx_bytes': st['rx']['bytes'], 'tx_bytes': st['tx']['bytes'],
                'rx_packets': st['rx']['packets'], 'tx_packets': st['tx']['packets']}

    def close(self) -> None:
        """Stop every process started here, then delete every namespace made here."""
        for p, _ in self.procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        end = time.monotonic() + 10.0
        for p, f in self.procs:
            try:
                p.wait(max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(5)
            f.close()
        self.procs.clear()
        for ns in reversed(self.made):
            subprocess.run(['ip', 'netns', 'del', ns], capture_output=True)
        self.made.clear()
        for d in self.shm_dir.values():   # segments of killed processes go too
            shutil.rmtree(d, ignore_errors=True)

    def __enter__(self) -> 'NetnsLab':
        return self.up()

    def __exit__(self, *exc) -> None:
        self.close()


class HostCluster:
    """A ceps node on `ceps_host` of a lab and worker pairs on the other hosts; searches run
    by the search client (`ros2 run ceps_node search`) on the ceps host."""

    def __init__(self, lab: NetnsLab, population: str, log_dir: Path, ceps_host: str = 'c',
                 ceps_cores: str | None = None):
        from tests.support import executable
        self.lab, self.host, self.log_dir = lab, ceps_host, Path(log_dir)
        self.exe = executable
        self.runs = 0
        self.ceps = lab.popen(ceps_host, [executable('ceps_node', 'ceps'), '--ros-args', '-p',
                                          f'population_file:={population}'],
                              self.log_dir / f'{ceps_host}-ceps.log', ceps_cores)
        self.workers: dict[str, str] = {}   # namespace -> host

    def add_worker(self, host: str, ns: str, cores: str | None = None) -> None:
        self.lab.start_pair(host, ns, self.log_dir, cores)
        self.workers[ns] = host

    def wait_for(self, namespaces: list[str], timeout: float = 60.0) -> set[str]:
        """Wait until the ceps host sees the ceps node and both nodes of every worker; the
        names it sees (RuntimeError if some are missing after `timeout`)."""
        want = {'/ceps', *(f'{ns}/{n}' for ns in namespaces for n in ('arm_sim', 'xcsf_policy'))}
        seen = self.lab.graph(self.host, want, timeout)
        if not want <= seen:
            raise RuntimeError(f"the ceps host does not see {sorted(want - seen)} "
                               f"(sees {sorted(seen)})")
        return seen

    def search(self, params: dict, workers: list[str], timeout: float = 600.0) -> dict:
        """One search on the named workers; its summary (search_client.run_search). Unless
        params say otherwise, outputs go to a fresh directory under log_dir, no resume."""
        self.runs += 1
        out = self.log_dir / f'summary-{self.runs}.json'
        params = {'output_dir': str(self.log_dir / f'run-{self.runs}'), 'resume': False, **params}
        sets = [a for k, v in params.items()
                for a in ('--set', f'{k}={json.dumps(v) if isinstance(v, (list, bool)) else v}')]
        p = self.lab.popen(self.host, [self.exe('ceps_node', 'search'), *sets, '--workers',
                                       ','.join(workers), '--summary', out, '--timeout',
                                       str(timeout)],
                           self.log_dir / f'search-{self.runs}.log')
        try:
            rc = p.wait(timeout + 60)
        except subprocess.TimeoutExpired:
            self.lab.stop(p)
            rc = None
        if rc != 0:
            log = (self.log_dir / f'search-{self.runs}.log').read_text(errors='replace')
            raise RuntimeError(f"search client exited with {rc}: {log[-3000:]}")
        return json.loads(out.read_text())
