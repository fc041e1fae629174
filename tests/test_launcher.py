"""The launcher starts real node processes and leaves none behind, also when one crashes."""
import os
import signal
import time

import pytest

from ceps_node.launcher import Launcher, NodeDied, NodeSpec


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_start_and_stop_all(tmp_path):
    with Launcher(tmp_path) as launch:
        p1 = launch.start(NodeSpec('arm_sim_node', 'arm_sim', namespace='/lt0'))
        p2 = launch.start(NodeSpec('arm_sim_node', 'arm_sim', namespace='/lt1', parameters={'mode': 'lockstep'}))
        time.sleep(2.0)
        launch.check()
        assert sorted(launch.alive()) == ['/lt0/arm_sim', '/lt1/arm_sim']
    assert _gone(p1.pid) and _gone(p2.pid)


def test_a_crashed_node_fails_the_launch_and_the_rest_is_stopped(tmp_path):
    with pytest.raises(NodeDied, match='/lt2/arm_sim'):
        with Launcher(tmp_path) as launch:
            victim = launch.start(NodeSpec('arm_sim_node', 'arm_sim', namespace='/lt2'))
            other = launch.start(NodeSpec('arm_sim_node', 'arm_sim', namespace='/lt3'))
            time.sleep(1.5)
            os.killpg(victim.pid, signal.SIGKILL)
            victim.wait(5)
            launch.check()
    assert _gone(other.pid)


def test_a_respawnable_node_comes_back_with_its_remembered_parameters(tmp_path):
    with Launcher(tmp_path, respawn_limit=1, respawn_delay_s=0.2) as launch:
        first = launch.start(NodeSpec('arm_sim_node', 'arm_sim', namespace='/lt4', respawn=True,
                                      parameters={'mode': 'lockstep'}))
        launch.remember('/lt4/arm_sim', {'seed': 5})
        time.sleep(1.5)
        launch.kill('/lt4/arm_sim')
        first.wait(5)
        with pytest.raises(NodeDied):        # respawning off: a death ends the launch
            launch.check()
        launch.respawning = True
        end = time.monotonic() + 5
        while launch.restarts.get('/lt4/arm_sim', 0) == 0 and time.monotonic() < end:
            launch.check()
            time.sleep(0.05)
        assert launch.restarts == {'/lt4/arm_sim': 1}
        assert launch.deaths == [{'node': '/lt4/arm_sim', 'code': -signal.SIGKILL}]
        second = launch.procs['/lt4/arm_sim'][1]
        assert second.pid != first.pid and second.poll() is None
        assert 'seed:=5' in ' '.join(second.args) and 'mode:=lockstep' in ' '.join(second.args)
        time.sleep(1.5)
        launch.kill('/lt4/arm_sim')
        second.wait(5)
        with pytest.raises(NodeDied, match='after 1 restarts'):   # respawn_limit reached
            launch.check()
    assert _gone(second.pid)


@pytest.mark.skipif(not __import__('shutil').which('setpriv'), reason='needs util-linux setpriv')
def test_nodes_end_with_a_killed_launcher(tmp_path):
    """SIGKILL of the launching process (no clean-up runs) still ends its nodes."""
    import subprocess
    import sys
    code = ("import sys, time\nfrom pathlib import Path\n"
            "from ceps_node.launcher import Launcher, NodeSpec\n"
            "l = Launcher(Path(sys.argv[1]))\n"
            "print(l.start(NodeSpec('arm_sim_node', 'arm_sim', namespace='/lt9')).pid, flush=True)\n"
            "time.sleep(600)\n")
    parent = subprocess.Popen([sys.executable, '-c', code, str(tmp_path)], stdout=subprocess.PIPE,
                              text=True)
    pid = int(parent.stdout.readline())
    try:
        time.sleep(2.0)
        assert not _gone(pid)
        parent.kill()
        parent.wait(10)
        deadline = time.monotonic() + 15
        while not _gone(pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _gone(pid), 'the node outlived its killed launcher'
    finally:
        parent.kill()
        if not _gone(pid):
            os.killpg(pid, signal.SIGKILL)
