"""Faults during the CEPS stage of the experiment: injection (tests) and the run's watch.

`experiment.kill: "NODE@K[+S]"` (off by default: '') kills NODE with SIGKILL during search
iteration K (1-based, as the progress lines "iteration K/T" count), S seconds (default 0)
after the iteration began for it:
- /wN/xcsf_policy kills itself (its die_at_iteration, set before the search) at the first
  batch states of the iteration: a delay-0 kill leaves the share unfinished for certain
  (its respawn, ready in ~2 s, can still finish it through the sim's resend of those
  states, batch_resend_s, before the ceps node sees the restart: the same result, no
  re-queue; tests/test_faults_experiment.py sets a long resend to test the re-queue);
- /wN/arm_sim is killed by the experiment when worker /wN's first share of the iteration
  was sent (seen on its arm/batch/request while /ceps/generation is the iteration's); a
  short share can be played before the kill lands;
- /ceps is killed when iteration K-1's progress arrived (K = 1: when the search started).
The kill fires once, also across restarts (a respawned node does not get die_at_iteration).

`SearchWatch` follows one CEPS run through the launcher's respawns: it polls ~/status,
starts a restarted ceps again (it resumes from its checkpoint; the pipeline waits for it),
fires the injected kill and writes the run's fault record. The launcher bounds the restarts
(respawn_limit); `remember_search` gives respawned nodes the run-time parameters.
"""
from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass
from typing import Callable

from arm_sim_node.generation import HEADER_FIELDS

from .driver import DriverError

KILL_FORMAT = 'NODE@ITERATION[+SECONDS], e.g. /w1/xcsf_policy@2 or /ceps@2+1.5'
_KILL = re.compile(r'^(/w(\d+)/(arm_sim|xcsf_policy)|/ceps)@(\d+)(?:\+(\d+(?:\.\d*)?))?$')


@dataclass(frozen=True)
class KillPlan:
    """Kill `node` (a launch label) during search iteration `iteration` (1-based),
    `delay_s` after that iteration began for it."""

    node: str
    iteration: int
    delay_s: float = 0.0

    @property
    def worker(self) -> str | None:
        """The worker namespace of a worker node ('/w1'), None for /ceps."""
        return None if self.node == '/ceps' else '/' + self.node.split('/')[1]

    @property
    def in_node(self) -> bool:
        """Whether the node kills itself (xcsf_policy: die_at_iteration), not the experiment."""
        return self.node.endswith('/xcsf_policy')


def arm_in_node(drv, plan: KillPlan | None) -> None:
    """Give an in-node kill plan to its node before the search (no-op for other plans)."""
    if plan is None or not plan.in_node:
        return
    drv.set_parameters(plan.node, {'die_at_iteration': plan.iteration,
                                   'die_delay_s': plan.delay_s})
    print(f"[experiment]   fault injection: {plan.node} kills itself at its first batch "
          f"states of iteration {plan.iteration}"
          f"{f' + {plan.delay_s:g} s' if plan.delay_s else ''}", flush=True)


def disarm_in_node(drv, plan: KillPlan | None) -> None:
    """After the search: a node that did not die (it got no states of that iteration) must
    not die in a later search or evaluation (no-op for other plans)."""
    if plan is None or not plan.in_node:
        return
    try:
        drv.set_parameters(plan.node, {'die_at_iteration': 0}, timeout=10.0)
    except DriverError:
        pass    # not up: a respawned node has no die_at_iteration


def parse_kill(text: str, workers: int, T: int) -> KillPlan | None:
    """The KillPlan of an experiment.kill setting ('' -> None); ValueError with the reason
    (format, a node that is not launched, an iteration outside 1..T)."""
    text = (text or '').strip()
    if not text:
        return None
    m = _KILL.match(text)
    if not m:
        raise ValueError(f"experiment.kill {text!r}: expected {KILL_FORMAT}")
    node, w, _, k, delay = m.groups()
    if w is not None and int(w) >= workers:
        raise ValueError(f"experiment.kill {text!r}: no worker /w{w} (experiment.workers = "
                         f"{workers}: /w0../w{workers - 1})")
    if not 1 <= int(k) <= T:
        raise ValueError(f"experiment.kill {text!r}: iteration {k} outside 1..{T} (ceps.T)")
    return KillPlan(node, int(k), float(delay or 0.0))


class KillSwitch:
    """When to fire a KillPlan, from the search's progress and the target worker's ready
    announcements (ROS-free: fed by the caller)."""

    def __init__(self, plan: KillPlan, clock: Callable[[], float] = time.monotonic):
        self.plan, self.clock = plan, clock
        self.armed_at: float | None = None
        self.fired = False

    def started(self) -> None:
        """The search started: iteration 1 began (for /ceps)."""
        if self.plan.worker is None and self.plan.iteration == 1:
            self._arm()

    def on_progress(self, iteration: int) -> None:
        """Progress of finished iteration `iteration` (1-based): iteration + 1 began."""
        if self.plan.worker is None and iteration == self.plan.iteration - 1:
            self._arm()

    def on_share(self, generation: int) -> None:
        """A share was sent to the target worker while generation `generation` (0-based =
        iteration - 1) was out."""
        if self.plan.worker is not None and generation == self.plan.iteration - 1:
            self._arm()

    def _arm(self) -> None:
        if self.armed_at is None:
            self.armed_at = self.clock()

    def due(self) -> bool:
        """True once (the caller kills then): armed and its delay has passed."""
        if self.fired or self.armed_at is None or \
                self.clock() - self.armed_at < self.plan.delay_s:
            return False
        self.fired = True
        return True


class SearchWatch:
    """done() for SystemDriver.spin_until over one CEPS run (module docstring). Needs the
    experiment's driver and launcher, the /ceps/progress messages list, and the kill plan."""

    def __init__(self, drv, launch, progress: list, plan: KillPlan | None, every: float = 1.0):
        self.drv, self.launch, self.progress, self.every = drv, launch, progress, every
        self.status: dict = {}
        self.switch = KillSwitch(plan) if plan and not plan.in_node else None
        self.ceps_starts = launch.restarts.get('/ceps', 0)
        self.seen, self.asked = 0, -float('inf')
        self.pending_start = False
        self.subs = []
        self.generation = -1                    # iteration - 1 of /ceps/generation
        self.deaths_before = len(launch.deaths)
        if self.switch and plan.worker:
            from std_msgs.msg import Float64MultiArray

            from .workers import GENERATION_TOPIC, LATCHED, RELIABLE, ns_join
            self.subs = [drv.node.create_subscription(
                Float64MultiArray, GENERATION_TOPIC, self._on_generation, LATCHED),
                drv.node.create_subscription(
                Float64MultiArray, ns_join(plan.worker, 'arm/batch/request'),
                self._on_share, RELIABLE)]
        if self.switch:
            self.switch.started()

    def _on_generation(self, msg) -> None:
        self.generation = int(msg.data[HEADER_FIELDS.index('iteration')])

    def _on_share(self, msg) -> None:
        """The target worker's share: arm, and kill now (mid-share) unless delayed."""
        self.switch.on_share(self.generation)
        self._fire()

    def _fire(self) -> None:
        if self.switch and self.switch.due():
            self.launch.kill(self.switch.plan.node)

    def done(self) -> bool:
        """Finished (done, failed or stopped, in self.status)? Restarts a respawned ceps."""
        for msg in self.progress[self.seen:]:
            if self.switch and isinstance(msg, dict) and 'iteration' in msg:
                self.switch.on_progress(int(msg['iteration']))
        self.seen = len(self.progress)
        self._fire()
        if '/ceps' not in self.launch.alive():
            return False                        # dead: the launcher's check respawns it
        n = self.launch.restarts.get('/ceps', 0)
        if n != self.ceps_starts:               # a new ceps process: resume the search
            self.ceps_starts, self.pending_start = n, True
            print(f"[experiment]   ceps restarted ({n} of {self.launch.respawn_limit}): the "
                  f"search resumes from its checkpoint", flush=True)
        if self.pending_start:
            # the dead process's services linger on the graph: start only once the new
            # process answers (idle), or the one start request could go to the dead one
            try:
                st = self.drv.trigger('/ceps/status', 10.0, self.launch.check)
            except DriverError:
                return False
            if st.get('state') == 'idle':
                self.drv.trigger('/ceps/start', 120.0, self.launch.check, idempotent=False)
                self.pending_start = False
            self.status.clear()
            return False
        now = time.monotonic()
        if now - self.asked >= self.every:
            self.asked = now
            try:
                st = self.drv.trigger('/ceps/status', 30.0, self.launch.check)
            except DriverError:    # ceps died during the call: the next round resumes it
                if '/ceps' in self.launch.alive() and \
                        self.launch.restarts.get('/ceps', 0) == self.ceps_starts:
                    raise
                return False
            self.status.clear()
            self.status.update(st)
        return self.status.get('state') in ('done', 'failed', 'stopped')

    def write(self, path, kill: str) -> None:
        """The run's fault record (report.json `faults`): the ceps node's counts ('search'),
        the process deaths during it (each restarted), the injected kill."""
        deaths = self.launch.deaths[self.deaths_before:]
        path.write_text(json.dumps({'search': self.status.get('faults', {}),
                                    'injected': kill or None, 'deaths': deaths,
                                    'restarts': len(deaths)}))

    def close(self) -> None:
        for sub in self.subs:
            self.drv.node.destroy_subscription(sub)
        self.subs = []


def remember_search(launch, workers: int, population, out, ceps: dict) -> None:
    """What the pipeline set on the nodes for the search, for their respawn: the workers'
    policies (population, generations, active), their sims (H and noise, as ceps sets them
    with configure_workers) and ceps (population, output_dir: a respawned ceps resumes)."""
    for k in range(workers):
        launch.remember(f'/w{k}/xcsf_policy', {'population_file': str(population),
                                               'use_generation': True, 'start_active': True})
        if ceps.get('configure_workers', True):
            launch.remember(f'/w{k}/arm_sim', {'horizon': int(ceps.get('H', 1000)),
                                              'noise_std': float(ceps.get('noise_std', 0.02))})
    launch.remember('/ceps', {'population_file': str(population), 'output_dir': str(out)})
