"""Share bookkeeping: a failed worker's rows are re-queued and the result is unchanged (no ROS)."""
from __future__ import annotations

import numpy as np
import pytest

from ceps_node.dispatch import Dispatcher, TrialCosts, balanced_owner
from ceps_node.optimizers import CEPS, CEPSConfig
from ceps_node.policies import LinearPolicy
from ceps_node.search import (InProcessEvaluator, by_trial, request_table, sample_means,
                              trial_targets)


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def setup(N=5, M=4):
    q = trial_targets(M, np.array([[1.0, 1.2], [0.6, 1.8], [1.4, 0.9], [0.3, 2.2]]))
    opt = CEPS(CEPSConfig(N=N, M=M, T=1, H=120, seed=4, eval_mean=False),
               np.random.default_rng(1).normal(0, 0.3, LinearPolicy.dim))
    gen = opt.ask()
    ev = InProcessEvaluator(LinearPolicy(), q, horizon=120)
    return gen, ev, request_table(gen, q, opt.noise_seed), ev(gen, opt.noise_seed)


def test_shares_cover_all_rows_once():
    gen, ev, rows, J = setup()
    d = Dispatcher(rows, ['/w0', '/w1', '/w2'], timeout_s=10)
    first = d.assign(ready={'/w1'})  # a worker ready first takes only its own part
    assert [w for w, _ in first] == ['/w1'] and len(first[0][1]) in (6, 7)
    sent = sorted(first + d.assign())
    assert [w for w, _ in sent] == ['/w0', '/w1', '/w2']
    assert sorted(np.concatenate([s[:, 0] for _, s in sent])) == list(range(20))
    assert d.assign() == []  # every worker holds a share
    for w, share in sent:
        d.on_result(w, ev.play(share, gen))
    assert d.finished and d.idle() == ['/w0', '/w1', '/w2']
    res = d.table()
    assert np.array_equal(sample_means(res[:, 0], res[:, 1], gen.N, gen.M), J)


def test_dead_worker_share_requeued_same_result():
    gen, ev, rows, J = setup()
    clock = Clock()
    d = Dispatcher(rows, ['/w0', '/w1'], timeout_s=5, clock=clock)
    (w0, s0), (w1, s1) = d.assign()
    d.on_result(w0, ev.play(s0, gen))
    # w1 answers part of its share, then dies: only the missing rows go back
    d.on_result(w1, ev.play(s1[:3], gen))
    assert d.fail(w1, 'killed') == len(s1) - 3
    (w, s), = d.assign()
    assert w == w0 and len(s) == len(s1) - 3
    d.on_result(w0, ev.play(s, gen))
    res = d.table()
    assert np.array_equal(sample_means(res[:, 0], res[:, 1], gen.N, gen.M), J)
    assert d.requeued == len(s1) - 3 and d.failed == {'/w1': 'killed'}


def test_worker_failing_before_ready_loses_its_part():
    gen, ev, rows, J = setup()
    d = Dispatcher(rows, ['/w0', '/w1', '/w2'], timeout_s=5)
    got = dict(d.assign(ready={'/w0', '/w2'}))
    assert d.fail('/w1', 'never ready') == 20 - sum(len(s) for s in got.values())
    for w, s in got.items():
        d.on_result(w, ev.play(s, gen))
    for w, s in d.assign(ready={'/w0', '/w2'}):  # the orphans, split between the two
        assert 0 < len(s) < 7
        d.on_result(w, ev.play(s, gen))
    res = d.table()
    assert np.array_equal(sample_means(res[:, 0], res[:, 1], gen.N, gen.M), J)


def test_timeout_and_late_answer():
    gen, ev, rows, J = setup()
    clock = Clock()
    d = Dispatcher(rows, ['/w0', '/w1'], timeout_s=5, clock=clock)
    (w0, s0), (w1, s1) = d.assign()
    d.on_result(w0, ev.play(s0, gen))
    clock.t = 6.0
    assert d.overdue() == ['/w1']
    d.fail('/w1', 'timeout')
    (w, s), = d.assign()
    late = ev.play(s1, gen)
    assert d.on_result('/w1', late) == len(s1)  # a late, identical answer is accepted
    assert d.on_result(w, ev.play(s, gen)) == 0  # and the re-queued copy adds nothing
    res = d.table()
    assert np.array_equal(sample_means(res[:, 0], res[:, 1], gen.N, gen.M), J)


def test_all_workers_failed_wait_for_a_restarted_one_and_bad_tables():
    gen, ev, rows, J = setup()
    d = Dispatcher(rows, ['/w0'], timeout_s=5)
    first = d.assign()
    assert d.fail('/w0', 'gone') == len(rows) and not d.live    # no raise: rows wait
    assert d.assign() == [] and d.unplayed() == len(rows)
    assert d.join('/w0') and not d.join('/w0') and '/w0' not in d.failed   # restarted
    (w, share), = d.assign()
    assert w == '/w0' and np.array_equal(share, first[0][1])
    d.on_result('/w0', ev.play(share, gen))
    assert d.finished and d.requeued_shares == 1 and d.joined == ['/w0']
    with pytest.raises(ValueError, match='unique'):
        Dispatcher(np.vstack([rows, rows[:1]]), ['/w0'], 5)
    d2 = Dispatcher(rows, ['/w0'], 5)
    (w, s), = d2.assign()
    foreign = ev.play(s, gen)
    foreign[:, 0] += 1000  # ids outside this iteration are ignored
    assert d2.on_result(w, foreign) == 0 and not d2.finished
    with pytest.raises(RuntimeError):
        d2.table()


def test_retry_of_a_single_worker_that_lost_its_share():
    gen, ev, rows, J = setup()
    clock = Clock()
    d = Dispatcher(rows, ['/w0'], timeout_s=5, clock=clock)
    (w, s), = d.assign()
    part = ev.play(s[:3], gen)
    d.on_result(w, part)                       # some rows answered, then silence
    clock.t = 6.0
    assert d.overdue() == ['/w0']
    assert d.retry('/w0') == len(s) - 3 and d.timeouts == {'/w0': 1}
    assert d.live == ['/w0'] and not d.overdue()
    (w2, s2), = d.assign()                     # the same worker gets the rest again
    assert w2 == '/w0' and len(s2) == len(s) - 3
    d.on_result(w2, ev.play(s2, gen))
    res = d.table()
    assert np.array_equal(sample_means(res[:, 0], res[:, 1], gen.N, gen.M), J)


def test_balanced_owner_cuts_contiguous_parts_of_equal_weight():
    even = balanced_owner(np.ones(20), 3)
    assert np.all(np.diff(even) >= 0) and sorted(np.bincount(even)) == [6, 7, 7]
    w = np.r_[np.full(50, 3.0), np.ones(50)]        # the first half costs 3x per row
    own = balanced_owner(w, 2)
    assert np.all(np.diff(own) >= 0) and np.bincount(own)[0] == 33
    sums = np.bincount(own, weights=w)
    assert abs(sums[0] - sums[1]) <= w.max()


def test_weighted_split_records_share_times_and_keeps_the_result():
    gen, ev, rows, J = setup()
    rows = by_trial(rows, gen.M)                      # shares of whole targets
    clock = Clock()
    costs = TrialCosts(gen.M)
    assert costs.weights(rows[:, 0]) is None          # nothing measured yet: even split
    d = Dispatcher(rows, ['/w0', '/w1'], timeout_s=10, clock=clock)
    (w0, s0), (w1, s1) = d.assign()
    clock.t = 2.0
    d.on_result(w0, ev.play(s0, gen))
    clock.t = 6.0
    d.on_result(w1, ev.play(s1, gen))
    assert [(w, len(i), s) for w, i, s in d.played] == [('/w0', 10, 2.0), ('/w1', 10, 6.0)]
    for _, ids, s in d.played:
        costs.update(ids, s)
    weights = costs.weights(rows[:, 0])
    assert weights is not None and set(np.round(weights, 6)) == {0.2, 0.6}
    d2 = Dispatcher(rows, ['/w0', '/w1'], timeout_s=10, weights=weights)
    shares = dict(d2.assign())
    assert len(shares['/w0']) > len(shares['/w1'])    # the slow share's rows move to /w0
    for w, share in shares.items():
        d2.on_result(w, ev.play(share, gen))
    res = d2.table()
    assert np.array_equal(sample_means(res[:, 0], res[:, 1], gen.N, gen.M), J)
    with pytest.raises(ValueError, match='positive'):
        Dispatcher(rows, ['/w0'], timeout_s=10, weights=np.zeros(len(rows)))


@pytest.mark.parametrize('speed', [(1.0, 1.0), (1.0, 0.5)])
def test_trial_costs_converge_to_equal_share_times(speed):
    """Targets whose rows cost 1..4 (a ramp), N = 8 variants each, on two hosts (the second
    possibly half as fast): the learned split evens the times out in a few iterations."""
    M, N = 121, 8
    true = np.linspace(1.0, 4.0, M)
    e = np.arange(N * M)
    ids = e[np.argsort(e % M, kind='stable')]      # by trial, as search.by_trial orders rows
    rows = np.c_[ids, np.zeros((ids.size, 3))]
    costs, spread = TrialCosts(M), []
    for _ in range(6):
        d = Dispatcher(rows, ['/w0', '/w1'], timeout_s=10, weights=costs.weights(ids))
        times = []
        for k, (w, share) in enumerate(d.assign()):
            e_share = share[:, 0].astype(int)
            times.append(true[e_share % M].sum() / speed[k])
            costs.update(e_share, times[-1])
        spread.append(max(times) / min(times))
    assert spread[0] > 1.5 and spread[-1] < 1.05


def test_expected_rows_answered_in_part_the_rest_played():
    """A worker expected to answer rows from its records (a recorded generation) is not sent
    them; what its answer leaves out goes back to the queue (its own part) and is played; a
    failed expected worker's rows go to the others; such shares teach TrialCosts nothing."""
    gen, ev, rows, J = setup()
    all_res = ev.play(rows, gen)
    d = Dispatcher(rows, ['/w0', '/w1'], timeout_s=5)
    assert d.expect('/w0', np.arange(0, 8)) == 8 and d.expect('/w0', [9]) == 0   # one share
    assert d.expect('/w2', [9]) == 0                                           # not live
    sent = d.assign()
    assert [w for w, _ in sent] == ['/w1']           # /w0 holds its expected rows
    assert not set(sent[0][1][:, 0].astype(int)) & set(range(8))
    d.on_result('/w0', all_res[:5])                  # the records covered 5 of the 8
    assert d.release('/w0') == 3 and d.release('/w0') == 0
    (w, s), = d.assign(ready={'/w0'})
    assert w == '/w0' and sorted(s[:, 0].astype(int)) == [5, 6, 7, 8, 9]   # all its part
    d.on_result('/w0', ev.play(s, gen))
    d.on_result('/w1', ev.play(sent[0][1], gen))
    for w, s in d.assign():
        d.on_result(w, ev.play(s, gen))
    res = d.table()
    assert np.array_equal(sample_means(res[:, 0], res[:, 1], gen.N, gen.M), J)
    assert d.recalled.sum() == 5 and set(d.answered_by) == {'/w0', '/w1'}
    assert all(not set(ids.tolist()) & set(range(5)) for _, ids, _ in d.played)

    d = Dispatcher(rows, ['/w0', '/w1'], timeout_s=5)
    d.expect('/w1', np.arange(10, 20))
    assert d.fail('/w1', 'restarted') == 10 and not d.expected
    for _ in range(3):
        for w, s in d.assign():
            d.on_result(w, ev.play(s, gen))
    res = d.table()
    assert np.array_equal(sample_means(res[:, 0], res[:, 1], gen.N, gen.M), J)
    assert not d.recalled.any()
