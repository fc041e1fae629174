"""Start and stop node processes as a group: the project's stand-in for `ros2 launch`.

Each node runs as its own process in its own process group (so a Ctrl-C to the launcher
does not race the nodes' own handlers); `stop_all` sends SIGINT to every group, then
SIGKILL after a grace period. A node that exits while the launch is up is a failure:
`check()` raises, and the context manager stops every other process on the way out --
unless the node is respawnable (NodeSpec.respawn) and respawning is on (`respawning`):
then `check()` starts it again after `respawn_delay_s`, with the parameters it was last
given (`remember`), at most `respawn_limit` times per node (then NodeDied). `deaths` and
`restarts` count what happened.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path


class NodeDied(RuntimeError):
    """A launched node exited while the launch was still up."""


@dataclass
class NodeSpec:
    """One node process: package, executable, namespace, parameter files and overrides."""

    package: str
    executable: str
    name: str | None = None
    namespace: str | None = None
    params_files: list[str] = field(default_factory=list)
    parameters: dict = field(default_factory=dict)
    respawn: bool = False
    """Start the process again when it dies while the launch's respawning is on."""

    def ros_args(self) -> list[str]:
        args = ['--ros-args']
        if self.name:
            args += ['-r', f'__node:={self.name}']
        if self.namespace:
            args += ['-r', f'__ns:={self.namespace}']
        for f in self.params_files:
            args += ['--params-file', str(f)]
        for k, v in self.parameters.items():
            args += ['-p', f'{k}:={_yaml_scalar(v)}']
        return args

    @property
    def label(self) -> str:
        ns = (self.namespace or '').rstrip('/')
        return f"{ns}/{self.name or self.executable}"


def _yaml_scalar(v) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, (list, tuple)):
        return '[' + ','.join(_yaml_scalar(x) for x in v) + ']'
    return str(v)


def workspace_root() -> Path:
    """The repository root (holds ros_ws/)."""
    env = os.environ.get('XCSF_ARM_ROOT')
    if env:
        return Path(env)
    for p in [Path.cwd(), *Path(__file__).resolve().parents]:
        if (p / 'ros_ws' / 'env.sh').exists():
            return p
    raise FileNotFoundError("cannot find the workspace root (ros_ws/env.sh); set XCSF_ARM_ROOT")


def executable_path(package: str, executable: str) -> Path:
    """Where colcon installed `ros2 run package executable`."""
    p = workspace_root() / 'ros_ws' / 'install' / package / 'lib' / package / executable
    if not p.exists():
        raise FileNotFoundError(f"{p} not found: run 'make setup'")
    return p


class Launcher:
    """Processes of one launch; use as a context manager so every process is stopped."""

    def __init__(self, log_dir: Path | str, echo: bool = False, respawn_limit: int = 3,
                 respawn_delay_s: float = 1.0):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.echo = echo
        self.procs: dict[str, tuple[NodeSpec, subprocess.Popen, object]] = {}
        self.respawn_limit, self.respawn_delay_s = int(respawn_limit), float(respawn_delay_s)
        self.respawning = False
        """Respawn the respawnable nodes that die (off: any death raises NodeDied)."""
        self.deaths: list[dict] = []          # {'node', 'code'} of every death seen
        self.restarts: dict[str, int] = {}    # node -> times started again
        self._dead_since: dict[str, float] = {}

    def start(self, spec: NodeSpec) -> subprocess.Popen:
        if spec.label in self.procs:
            raise ValueError(f"node {spec.label} already launched")
        return self._spawn(spec, 'wb')

    def _spawn(self, spec: NodeSpec, mode: str) -> subprocess.Popen:
        log = open(self.log_path(spec.label), mode)
        cmd = [*_ORPHAN_GUARD, str(executable_path(spec.package, spec.executable)), *spec.ros_args()]
        # several nodes share the cores: BLAS thread pools of their own only fight each other
        env = {**os.environ, 'OPENBLAS_NUM_THREADS': os.environ.get('OPENBLAS_NUM_THREADS', '1')}
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True, env=env)
        self.procs[spec.label] = (spec, proc, log)
        if self.echo:
            print(f"[launch] started {spec.label} (pid {proc.pid})", file=sys.stderr, flush=True)
        return proc

    def check(self) -> None:
        """Raise NodeDied if a launched process has exited; a respawnable one (while
        respawning is on) is started again instead, after respawn_delay_s, up to
        respawn_limit times."""
        for label, (spec, proc, log) in list(self.procs.items()):
            rc = proc.poll()
            if rc is None:
                continue
            n = self.restarts.get(label, 0)
            if not (spec.respawn and self.respawning and n < self.respawn_limit):
                limit = f" after {n} restarts (respawn_limit {self.respawn_limit})" if n else ''
                raise NodeDied(f"node {label} exited with code {rc}{limit}; "
                               f"log: {self.log_path(label)}")
            now = time.monotonic()
            if label not in self._dead_since:
                self._dead_since[label] = now
                self.deaths.append({'node': label, 'code': rc})
                self._echo(f"{label} exited with code {rc}: restart {n + 1} of "
                           f"{self.respawn_limit} in {self.respawn_delay_s} s")
            if now - self._dead_since[label] >= self.respawn_delay_s:
                del self._dead_since[label]
                log.close()
                self.restarts[label] = n + 1
                self._spawn(spec, 'ab')

    def remember(self, label: str, parameters: dict) -> None:
        """Parameters a node was given at run time: a respawned process starts with them."""
        if label in self.procs:
            self.procs[label][0].parameters.update(parameters)

    def kill(self, label: str, sig: int = signal.SIGKILL) -> None:
        """Send sig to a node's process group (fault injection)."""
        self._echo(f"fault injection: signal {sig} to {label}")
        _signal_group(self.procs[label][1], sig)

    def pid(self, label: str) -> int:
        return self.procs[label][1].pid

    def _echo(self, text: str) -> None:
        if self.echo:
            print(f"[launch] {text}", file=sys.stderr, flush=True)

    def log_path(self, label: str) -> Path:
        return self.log_dir / (label.strip('/').replace('/', '.') + '.log')

    def alive(self) -> list[str]:
        return [lb for lb, (_, p, _) in self.procs.items() if p.poll() is None]

    def stop(self, label: str, grace_s: float = 5.0) -> int | None:
        spec, proc, log = self.procs.pop(label)
        _stop_group(proc, grace_s)
        log.close()
        return proc.returncode

    def stop_all(self, grace_s: float = 5.0) -> None:
        for _, proc, _ in self.procs.values():
            _signal_group(proc, signal.SIGINT)
        end = time.monotonic() + grace_s
        for _, proc, _ in self.procs.values():
            try:
                proc.wait(max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal_group(proc, signal.SIGKILL)
                proc.wait(5)
        for _, _, log in self.procs.values():
            log.close()
        if self.echo and self.procs:
            print(f"[launch] stopped {len(self.procs)} nodes", file=sys.stderr, flush=True)
        self.procs.clear()

    def __enter__(self) -> 'Launcher':
        return self

    def __exit__(self, *exc) -> None:
        self.stop_all()


_ORPHAN_GUARD = ['setpriv', '--pdeathsig', 'INT', '--'] if shutil.which('setpriv') else []
"""A node gets SIGINT when the launcher's process dies, even by SIGKILL (util-linux setpriv
sets PR_SET_PDEATHSIG, then execs the node): no node outlives a killed experiment. Without
setpriv a killed launcher leaves its nodes running (a normal exit stops them)."""


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass


def _stop_group(proc: subprocess.Popen, grace_s: float) -> None:
    _signal_group(proc, signal.SIGINT)
    try:
        proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        _signal_group(proc, signal.SIGKILL)
        proc.wait(5)
