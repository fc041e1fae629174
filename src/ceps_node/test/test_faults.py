"""Fault injection settings and the kill switch (ROS-free)."""
import pytest

from ceps_node.faults import KillPlan, KillSwitch, parse_kill
from ceps_node.workers import restarted


def test_kill_setting_is_validated_with_clear_errors():
    assert parse_kill('', 2, 3) is None
    assert parse_kill('/w1/xcsf_policy@2', 2, 3) == KillPlan('/w1/xcsf_policy', 2, 0.0)
    assert parse_kill('/ceps@1+1.5', 2, 3) == KillPlan('/ceps', 1, 1.5)
    assert parse_kill('/w0/arm_sim@3', 1, 3).worker == '/w0'
    for bad, why in (('w1/xcsf_policy@2', 'expected NODE@ITERATION'), ('/w1/qops@2', 'expected'),
                     ('/w1/xcsf_policy', 'expected'), ('/w1/xcsf_policy@x', 'expected'),
                     ('/w2/arm_sim@1', 'no worker /w2'), ('/ceps@0', r'outside 1\.\.3'),
                     ('/ceps@4', r'outside 1\.\.3'), ('/ceps@1+', 'expected')):
        with pytest.raises(ValueError, match=why):
            parse_kill(bad, 2, 3)


def test_kill_switch_fires_once_when_the_iteration_began():
    t = [0.0]
    worker = KillSwitch(KillPlan('/w1/xcsf_policy', 2, 0.5), clock=lambda: t[0])
    worker.started()
    worker.on_progress(1)                 # progress does not arm a worker kill
    worker.on_share(0)                    # generation 0 = iteration 1: too early
    assert not worker.due()
    worker.on_share(1)
    assert not worker.due()               # 0.5 s later
    t[0] = 0.6
    assert worker.due() and not worker.due()
    ceps = KillSwitch(KillPlan('/ceps', 1), clock=lambda: t[0])
    ceps.started()
    assert ceps.due()
    ceps2 = KillSwitch(KillPlan('/ceps', 3), clock=lambda: t[0])
    ceps2.started()
    ceps2.on_share(2)
    ceps2.on_progress(1)
    assert not ceps2.due()
    ceps2.on_progress(2)
    assert ceps2.due()


def test_a_restart_is_a_new_endpoint_not_a_late_dropped_one():
    a, b, c = b'a', b'b', b'c'
    assert not restarted(None, ((a,), (b,)))
    assert not restarted(((a,), (b,)), ((a,), (b,)))
    assert restarted(((a,), (b,)), ((a, c), (b,)))     # a new sim beside the dead one
    assert restarted(((a,), (b,)), ((a,), (c,)))       # a new policy
    assert not restarted(((a, c), (b,)), ((c,), (b,)))  # the dead one's endpoint dropped


class Graph:
    """What a WorkerLink asks of its node and its ready subscription: endpoints on the
    graph by topic, and how many ready writers have matched."""

    def __init__(self):
        self.readers, self.writers, self.matched = [], [], 0

    def get_subscriptions_info_by_topic(self, topic):
        return self.readers

    def get_publishers_info_by_topic(self, topic):
        return self.writers

    def get_publisher_count(self):
        return self.matched


def test_a_worker_is_alive_only_with_the_endpoints_of_its_incarnation():
    """The policy's ready writer can match the ceps node's reader before the graph lists
    it: a worker alive then had an incarnation without it, and the writer's listing a
    moment later read as a restart (both workers failed in a CI run, nothing restarted)."""
    from types import SimpleNamespace as E
    from ceps_node.workers import WorkerLink
    g = Graph()
    link = WorkerLink.__new__(WorkerLink)
    link.node, link.sub_ready = g, g
    link.request_topic, link.ready_topic = '/w0/arm/batch/request', '/w0/xcsf_policy/generation_ready'
    g.readers = [E(node_name='arm_sim', endpoint_gid=b's'), E(node_name='xcsf_policy', endpoint_gid=b'r')]
    g.matched = 1                  # matched, not listed yet
    assert not link.alive()
    g.writers = [E(node_name='xcsf_policy', endpoint_gid=b'p')]
    assert link.alive()
    before = link.incarnation()
    assert before == ((b's',), (b'p',))   # the policy's request reader is not the sim's
    assert not restarted(before, link.incarnation())
    g.matched = 0                  # listed, not matched: no ready can reach us yet
    assert not link.alive()
