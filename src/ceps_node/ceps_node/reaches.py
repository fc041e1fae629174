"""reaches.gif: the arm reaching, QOPS beside the XCSF policy and the tuned policy, on a few
test targets, drawn from the figure trajectories of a report (matplotlib's PillowWriter,
no external encoder).

A report keeps each trajectory as its end-effector path (trajectories.<row>_test[k].xy,
one point per 2 ms step); `joint_path` recovers the joint angles from it (of the two
inverse-kinematics branches, the smoother sequence), and arm_sim_node.markers.arm_points
gives the drawn links, as in the live arm's markers. Targets are played one after the
other, all panels at once, in real time (`stride` steps per frame at 1 / (stride dt) fps),
each held for `hold_s` at its end.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.animation import PillowWriter  # noqa: E402

from arm_sim_node.markers import arm_points  # noqa: E402
from arm_sim_node.plant import DEFAULT, ArmParams, inverse_kinematics  # noqa: E402
from arm_sim_node.task import TASK  # noqa: E402

from . import report as report_mod  # noqa: E402

ROWS = ('qops_test', 'xcsf_test', 'ceps_test')
"""Trajectory lists of the report drawn side by side (a missing one: an empty panel)."""


def joint_path(xy: np.ndarray, q0=None, params: ArmParams = DEFAULT) -> np.ndarray:
    """Joint angles (T, 2) [rad] of an end-effector path xy (T, 2) [m].

    Each point has two inverse-kinematics solutions, elbow q2 >= 0 and its mirror q2 <= 0
    (kept where inside the joint box); they meet where the arm is straight, so the branch
    can change there. Chosen: the first point on the branch nearer q0 (default the start
    posture), then the sequence with the least sum of squared second differences (dynamic
    programming over pairs of branches), i.e. the motion without kinks."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    qp, _ = inverse_kinematics(xy, params)
    phi = np.arctan2(params.l2 * np.sin(qp[:, 1]), params.l1 + params.l2 * np.cos(qp[:, 1]))
    lo, hi = np.asarray(params.q_min), np.asarray(params.q_max)
    qm = np.stack([(qp[:, 0] + 2 * phi - lo[0]) % (2 * np.pi) + lo[0], -qp[:, 1]], -1)
    cand = np.stack([qp, qm])                                           # (2, T, 2)
    ok = np.all((cand >= lo - 1e-9) & (cand <= hi + 1e-9), -1)          # (2, T)
    ok[:, ~ok.any(0)] = True                                            # neither: both
    pen = np.where(ok, 0.0, np.inf)
    q0 = np.asarray(params.q_start if q0 is None else q0, dtype=float)
    first = np.linalg.norm(cand[:, 0] - q0, axis=-1)
    pen[:, 0] += np.where(first <= first.min() + 1e-9, 0.0, np.inf)
    T = len(xy)
    if T < 2:
        return cand[int(np.argmin(pen[:, 0])), :1].copy()
    # D[a, b]: least cost of a path with branch a at t-1 and b at t
    D = pen[:, 0, None] + pen[None, :, 1] + \
        np.sum((cand[None, :, 1] - cand[:, None, 0]) ** 2, -1)
    back = np.zeros((T, 2, 2), dtype=np.int8)
    for t in range(2, T):
        acc = D[:, :, None] + pen[None, None, :, t] + np.sum(
            (cand[None, None, :, t] - 2 * cand[None, :, None, t - 1]
             + cand[:, None, None, t - 2]) ** 2, -1)                   # [a, b, c]
        back[t] = np.argmin(acc, axis=0)
        D = np.min(acc, axis=0)
    b, c = np.unravel_index(int(np.argmin(D)), D.shape)
    branch = np.empty(T, dtype=int)
    branch[T - 1], branch[T - 2] = c, b
    for t in range(T - 1, 1, -1):
        branch[t - 2] = back[t, branch[t - 1], branch[t]]
    return cand[branch, np.arange(T)]


def _row_titles(report: dict) -> dict:
    return {'qops_test': 'QOPS', 'xcsf_test': 'XCSF policy',
            'ceps_test': f"XCSF policy + {report_mod.optimizer_label(report)}"}


def select_targets(report: dict, n: int = 4) -> list[int]:
    """Indices into trajectories.qops_test of n targets spread over the figure targets
    that every recorded row has (n or fewer; [] without trajectories)."""
    trajs = report.get('trajectories', {})
    rows = [r for r in ROWS if trajs.get(r)]
    if 'qops_test' not in rows:
        return []
    have = [{tuple(np.round(tr['target'], 9)) for tr in trajs[r]} for r in rows]
    common = [i for i, tr in enumerate(trajs['qops_test'])
              if all(tuple(np.round(tr['target'], 9)) in h for h in have)]
    if not common:
        return []
    pick = np.unique(np.linspace(0, len(common) - 1, min(n, len(common))).round().astype(int))
    return [common[i] for i in pick]


def reaches_gif(report: dict, path: Path, n_targets: int = 4, stride: int = 20,
                hold_s: float = 0.6, dpi: int = 72) -> Path | None:
    """Write the GIF to path (None, and nothing written, if the report has no test
    trajectories); returns the path."""
    trajs = report.get('trajectories', {})
    picks = select_targets(report, n_targets)
    if not picks:
        return None
    dt, titles = DEFAULT.dt, _row_titles(report)
    fig, axes = plt.subplots(1, len(ROWS), figsize=(3.1 * len(ROWS), 3.4))
    test = np.asarray(report['targets']['test_xy'])
    panels = []
    from .figures import workspace_outline  # figures draws this GIF too
    for ax, row in zip(axes, ROWS):
        workspace_outline(ax)
        ax.plot(test[:, 0], test[:, 1], '.', color='0.8', ms=2)
        x0, y0, w, h = ax.dataLim.bounds        # room for the ring of an edge target
        ax.set_xlim(x0 - 0.04, x0 + w + 0.04)
        ax.set_ylim(y0 - 0.04, y0 + h + 0.04)
        ax.set_aspect('equal')
        ax.set_xticks([])
        ax.set_yticks([])
        goal = plt.Circle((0, 0), TASK.reach_radius, color='tab:green', alpha=0.6)
        ax.add_patch(goal)                      # to scale, and a ring to find it by
        ring, = ax.plot([], [], 'o', ms=11, mfc='none', mec='tab:green', mew=1.5)
        path_ln, = ax.plot([], [], '-', color='tab:blue', lw=1)
        arm_ln, = ax.plot([], [], '-o', color='0.25', lw=3, ms=5, mfc='k', solid_capstyle='round')
        hand_ln, = ax.plot([], [], 'o', color='gold', mec='k', ms=6)
        title = ax.set_title(titles[row], fontsize=9)
        if not trajs.get(row):
            ax.text(0.5, 0.5, 'not recorded\nin this report', transform=ax.transAxes,
                    ha='center', va='center', color='0.4', fontsize=9)
        panels.append((row, goal, ring, path_ln, arm_ln, hand_ln, title))
    sup = fig.suptitle('', fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = PillowWriter(fps=1.0 / (stride * dt))
    with writer.saving(fig, str(path), dpi):
        for k, i in enumerate(picks):
            target = np.asarray(trajs['qops_test'][i]['target'])
            key = tuple(np.round(target, 9))
            seg = {}
            for row in ROWS:
                tr = next((t for t in trajs.get(row, []) if tuple(np.round(t['target'], 9)) == key),
                          None)
                if tr is not None:
                    xy = np.asarray(tr['xy'])
                    seg[row] = (xy, arm_points(joint_path(xy)), bool(tr.get('reached', True)))
            T = max(len(s[0]) for s in seg.values())
            steps = list(range(0, T, stride)) + [T - 1] * (1 + int(round(hold_s / (stride * dt))))
            sup.set_text(f"test target {k + 1}/{len(picks)}: ({target[0]:.3f}, {target[1]:.3f}) m")
            for h in steps:
                for row, goal, ring, path_ln, arm_ln, hand_ln, title in panels:
                    goal.center = tuple(target)
                    ring.set_data([target[0]], [target[1]])
                    if row not in seg:
                        continue
                    xy, pts, reached = seg[row]
                    j = min(h, len(xy) - 1)
                    path_ln.set_data(xy[:j + 1, 0], xy[:j + 1, 1])
                    arm_ln.set_data(pts[j, :, 0], pts[j, :, 1])
                    hand_ln.set_data(pts[j, 2:, 0], pts[j, 2:, 1])
                    end = h >= len(xy) - 1
                    state = ((f'reached in {len(xy) * dt:.2f} s' if reached else 'not reached')
                             if end else f't = {j * dt:.2f} s')
                    title.set_text(f"{titles[row]}\n{state}")
                writer.grab_frame()
    plt.close(fig)
    return path
