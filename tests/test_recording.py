"""SystemDriver.run_batch records every state of the episodes it is asked to, through the
processes (arm_sim in lock-step, an xcsf_policy): a play whose recording lost states
(dropped here in the client, as a loaded client loses them when the sim's writer history
overflows) is completed by playing the same request again, bit for bit; a recording that
stays incomplete is a clear error, not a shorter episode."""
from __future__ import annotations

import numpy as np
import pytest

from ceps_node.driver import RECORD_ATTEMPTS, DriverError, SystemDriver
from tests.support import tiny_population
from xcsf_policy_node.run_selection import workspace_targets

NS = '/rec'


@pytest.fixture
def driver(start_node, tmp_path):
    population = tiny_population(tmp_path / 'pop.npz')
    start_node('arm_sim_node', 'arm_sim', '--ros-args', '-r', f'__ns:={NS}',
               '-p', 'mode:=lockstep', '-p', 'horizon:=120')
    start_node('xcsf_policy_node', 'xcsf_policy', '--ros-args', '-r', f'__ns:={NS}',
               '-p', f'population_file:={population}')
    drv = SystemDriver('recording_client')
    yield drv
    drv.close()


def lossy(drv, monkeypatch, plays: list, lose: int) -> None:
    """Make drv lose the states rows t = 5..8 of two recorded episodes in its first `lose`
    plays; plays collects one entry per play."""
    real = drv._play

    def play(ns, req, rec_ids, blocks, timeout, check):
        n = len(blocks)
        out = real(ns, req, rec_ids, blocks, timeout, check)
        if len(plays) < lose:
            for k in range(n, len(blocks)):
                b = blocks[k]
                blocks[k] = b[~(np.isin(b[:, 0], rec_ids[:2]) & (b[:, 1] >= 5) & (b[:, 1] <= 8))]
        plays.append(len(plays))
        return out
    monkeypatch.setattr(drv, '_play', play)


def test_a_lost_recording_is_completed_by_playing_the_request_again(driver, monkeypatch):
    q, ids = workspace_targets(6, 1), np.arange(6) + 100
    table, rec = driver.run_batch(NS, q, 7, episode_ids=ids, record=ids, timeout=120.0)
    assert sorted(rec) == ids.tolist()
    for i, row in zip(ids, table):   # every step t = 0 .. steps - 1 of each episode
        assert np.array_equal(rec[i][:, 1], np.arange(int(row[3])))
    plays: list = []
    lossy(driver, monkeypatch, plays, lose=1)   # the first play loses states
    again, rec2 = driver.run_batch(NS, q, 7, episode_ids=ids, record=ids, timeout=120.0)
    assert len(plays) == 2 and np.array_equal(again, table)
    assert all(np.array_equal(rec2[i], rec[i]) for i in ids)


def test_a_recording_that_stays_incomplete_is_an_error(driver, monkeypatch):
    q, ids = workspace_targets(3, 2), np.arange(3)
    plays: list = []
    lossy(driver, monkeypatch, plays, lose=RECORD_ATTEMPTS)
    with pytest.raises(DriverError, match='still incomplete'):
        driver.run_batch(NS, q, 7, episode_ids=ids, record=ids, timeout=120.0)
    assert len(plays) == RECORD_ATTEMPTS
    plays.clear()   # without a recording a request is played once
    table, rec = driver.run_batch(NS, q, 7, episode_ids=ids, timeout=120.0)
    assert len(plays) == 1 and rec == {} and len(table) == 3
