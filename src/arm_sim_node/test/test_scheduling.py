"""SCHED_FIFO for one thread, normal scheduling for the workers it starts (Linux)."""
import os
import threading

import pytest

from arm_sim_node.realtime import normal_scheduling, set_fifo_priority


def _in_thread(fn):
    out = {}
    t = threading.Thread(target=lambda: out.update(r=fn()))
    t.start()
    t.join()
    return out['r']


def test_fifo_thread_and_the_workers_it_starts():
    def body():
        err = set_fifo_priority(5)
        if err:
            return 'refused', err
        inherited = _in_thread(lambda: os.sched_getscheduler(0))
        reset = _in_thread(lambda: (normal_scheduling(), os.sched_getscheduler(0))[1])
        mine = os.sched_getscheduler(0)
        back = set_fifo_priority(0), os.sched_getscheduler(0)
        return mine, inherited, reset, back

    r = _in_thread(body)
    if r[0] == 'refused':
        assert 'SCHED_FIFO 5 refused' in r[1]
        pytest.skip(r[1])
    # a thread started by a SCHED_FIFO thread inherits the policy until it resets itself
    assert r == (os.SCHED_FIFO, os.SCHED_FIFO, os.SCHED_OTHER, (None, os.SCHED_OTHER))
    assert os.sched_getscheduler(0) == os.SCHED_OTHER   # only the threads asked changed


def test_bad_priority_is_refused_with_the_reason():
    err = _in_thread(lambda: (set_fifo_priority(100), os.sched_getscheduler(0)))
    assert err[0].startswith('SCHED_FIFO 100 refused') and err[1] == os.SCHED_OTHER
