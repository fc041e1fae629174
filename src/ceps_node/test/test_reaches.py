"""reaches.gif: joint angles back from end-effector paths, the GIF from a report, and
drawing the figures again from a results directory."""
import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from arm_sim_node import plant, task
from ceps_node import reaches


def passive_drift(steps: int = 1000) -> np.ndarray:
    """Joint angles (steps, 2) of the arm with every muscle off: q2 crosses 0 to -0.2."""
    x, qs = plant.start_state(1), []
    for _ in range(steps):
        qs.append(x[0, :2].copy())
        x = plant.step(x, np.zeros((1, 6)))
    return np.array(qs)


def test_joint_path_recovers_both_elbow_branches():
    q = passive_drift()
    assert q[0, 1] > 0.5 and (q[:, 1] < 0).sum() > 500 and q[-1].tolist() == [2.6, -0.2]
    back = reaches.joint_path(plant.forward_kinematics(q))
    np.testing.assert_allclose(back, q, rtol=0, atol=1e-9)
    ik, _ = plant.inverse_kinematics(plant.forward_kinematics(q))   # elbow-positive only
    assert np.abs(ik - q).max() > 0.3
    # a reach staying elbow-positive, bouncing near (not through) the straight arm
    t = np.linspace(0, 1, 300)[:, None]
    q = np.column_stack([0.5 + 0.8 * t[:, 0], 0.59 - 0.55 * np.sin(np.pi * t[:, 0])])
    assert q[:, 1].min() > 0.03
    np.testing.assert_allclose(reaches.joint_path(plant.forward_kinematics(q)), q, atol=1e-9)
    assert reaches.joint_path(plant.forward_kinematics(q[:1])).shape == (1, 2)


def fake_report(rows=('qops_test', 'xcsf_test', 'ceps_test'), n=3, steps=(40, 90, 60)) -> dict:
    """A report with recorded trajectories: the passive drift toward n test targets."""
    tt = task.test_targets()
    q = passive_drift(max(steps))
    trajs = {r: [{'xy': plant.forward_kinematics(q[:s]).tolist(), 'target': tt.xy[k].tolist(),
                  'reached': r == 'qops_test'} for k in range(n)]
             for r, s in zip(rows, steps)}
    return {'config': {'nodes': {'ceps': {'optimizer': 'sep_cma'}}},
            'targets': {'test_xy': tt.xy.tolist()}, 'trajectories': trajs}


def test_gif_plays_every_selected_target_in_real_time(tmp_path):
    rep = fake_report()
    assert reaches.select_targets(rep, 2) == [0, 2] and reaches.select_targets(rep, 9) == [0, 1, 2]
    path = reaches.reaches_gif(rep, tmp_path / 'r.gif', n_targets=2, stride=10, hold_s=0.1)
    im = Image.open(path)
    assert im.format == 'GIF' and im.info['duration'] == 20           # 10 steps of 2 ms
    durations = []
    for k in range(im.n_frames):          # Pillow merges identical frames (the held ones)
        im.seek(k)
        durations.append(im.info['duration'])
    assert sum(durations) == 2 * (9 + 6) * 20   # per target: 90 steps in 9 frames, 6 held
    assert im.n_frames == 2 * (9 + 1)
    assert path.stat().st_size < 2_000_000
    # a report without the tuned policy: its panel is empty, the GIF still made
    part = fake_report(rows=('qops_test', 'xcsf_test'), steps=(40, 90))
    assert reaches.reaches_gif(part, tmp_path / 'p.gif', n_targets=1, stride=30).exists()
    assert reaches.reaches_gif({'targets': {}, 'trajectories': {}}, tmp_path / 'n.gif') is None
    assert not (tmp_path / 'n.gif').exists()


def test_figures_drawn_again_from_a_results_dir(tmp_path):
    from ceps_node.report import build_report
    tt, lt = task.test_targets(), task.learning_targets()
    per = {'qops': {'J': np.full(121, 25.0), 'reached': np.ones(121, bool)}}
    rep = build_report({}, {'test_xy': tt.xy, 'learning_xy': lt.xy}, per, {},
                       task.reduced_indices(tt).tolist(),
                       extra={'trajectories': fake_report(n=2)['trajectories']})
    (tmp_path / 'report.json').write_text(json.dumps(rep))
    cmd = [sys.executable, '-m', 'ceps_node.figures', str(tmp_path), '--only', 'reaches']
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert [p.name for p in tmp_path.iterdir() if p.suffix != '.json'] == ['reaches.gif']
    bad = subprocess.run([sys.executable, '-m', 'ceps_node.figures', str(tmp_path / 'none')],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and 'report.json' in bad.stderr
    (tmp_path / 'report.json').write_text('{"config": {}}')
    bad = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "missing key 'table1'" in bad.stderr


@pytest.mark.parametrize('only', [['fig4_workspace']])
def test_draw_all_only(tmp_path, only):
    from ceps_node import figures
    rep = {'targets': {'test_xy': task.test_targets().xy.tolist(),
                       'learning_xy': task.learning_targets().xy.tolist()}}
    assert [p.name for p in figures.draw_all(rep, tmp_path, only)] == ['fig4_workspace.png']
