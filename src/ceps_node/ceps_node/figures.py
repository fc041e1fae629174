"""The paper's figures, drawn from a report (report.json) with matplotlib (Agg, PNG).

fig4_workspace: the workspace, learning and test targets, the arm at its start posture.
fig5_trajectories: end-effector paths of QOPS (learning, test) and of the XCSF policy.
fig6_performance: performance maps of QOPS, XCSF and XCSF+CEPS over the workspace.
ceps_curve: CEPS learning curve (best and mean J per iteration).
reaches.gif: the arm reaching, QOPS, XCSF and the tuned policy side by side (reaches.py).

Again from an existing results directory (its report.json), e.g. after a change here:

    python -m ceps_node.figures results/default [--only reaches]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.tri as mtri  # noqa: E402
import numpy as np  # noqa: E402

from arm_sim_node.plant import DEFAULT, forward_kinematics  # noqa: E402

from . import report as report_mod  # noqa: E402

TITLES = {'qops': 'QOPS', 'xcsf': 'XCSF policy', 'dagger': 'XCSF + DAgger',
          'wide_demos': 'XCSF, wide demos'}  # 'ceps': named after the optimiser that ran


def workspace_outline(ax, params=DEFAULT) -> None:
    """Boundary of the reachable space: the joint box's edges mapped through the kinematics."""
    lo, hi = np.asarray(params.q_min), np.asarray(params.q_max)
    t = np.linspace(0, 1, 200)
    edges = [np.stack([lo[0] + (hi[0] - lo[0]) * t, np.full_like(t, v)], 1) for v in (lo[1], hi[1])]
    edges += [np.stack([np.full_like(t, v), lo[1] + (hi[1] - lo[1]) * t], 1) for v in (lo[0], hi[0])]
    for e in edges:
        xy = forward_kinematics(e, params)
        ax.plot(xy[:, 0], xy[:, 1], color='0.6', lw=0.8)


def _arm(ax, q=None, params=DEFAULT) -> None:
    q = np.asarray(params.q_start if q is None else q)
    elbow = params.l1 * np.array([np.cos(q[0]), np.sin(q[0])])
    hand = forward_kinematics(q, params)
    ax.plot([0, elbow[0], hand[0]], [0, elbow[1], hand[1]], color='k', lw=3, solid_capstyle='round')
    ax.plot(*hand, marker='*', color='gold', ms=14, mec='k', zorder=5)


def _frame(ax, title: str) -> None:
    ax.set_aspect('equal')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title(title)


def fig4_workspace(report: dict, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(6, 5.5))
    workspace_outline(ax)
    _arm(ax)
    test, learn = np.asarray(report['targets']['test_xy']), np.asarray(report['targets']['learning_xy'])
    ax.plot(test[:, 0], test[:, 1], 'x', color='tab:red', label=f'test targets ({len(test)})')
    ax.plot(learn[:, 0], learn[:, 1], '.', color='tab:blue', label=f'learning targets ({len(learn)})')
    _frame(ax, 'Arm workspace (paper Fig. 4)')
    ax.legend(loc='lower left', fontsize=8)
    return _save(fig, path)


def fig5_trajectories(report: dict, path: Path) -> Path:
    trajs = report.get('trajectories', {})
    panels = [('qops_learning', 'QOPS, learning targets (a)'), ('qops_test', 'QOPS, test targets (b)'),
              ('xcsf_test', 'XCSF policy, test targets (c)')]
    fig, axes = plt.subplots(1, 3, figsize=(15, 5))
    learn = np.asarray(report['targets']['learning_xy'])
    for ax, (key, title) in zip(axes, panels):
        workspace_outline(ax)
        for tr in trajs.get(key, []):
            p = np.asarray(tr['xy'])
            ax.plot(p[:, 0], p[:, 1], lw=0.8, color='tab:green' if tr.get('reached', True) else 'tab:red')
            ax.plot(*tr['target'], 'x', color='k', ms=5)
        if key != 'qops_learning':
            ax.plot(learn[:, 0], learn[:, 1], '.', color='tab:blue', ms=3)
        ax.plot(*forward_kinematics(np.asarray(DEFAULT.q_start)), 'o', color='k')
        _frame(ax, title)
    return _save(fig, path)


def fig6_performance(report: dict, path: Path) -> Path:
    test = np.asarray(report['targets']['test_xy'])
    learn = np.asarray(report['targets']['learning_xy'])
    rows = [r for r in ('qops', 'xcsf', 'ceps', *report_mod.OPTIONAL_ROWS)
            if report['per_target'].get(r)]
    values = {r: np.asarray(report['per_target'][r], float) for r in rows}
    lo = min(0.0, *(np.percentile(v, 5) for v in values.values())) if values else 0.0
    hi = max(v.max() for v in values.values()) if values else 1.0
    fig, axes = plt.subplots(1, max(1, len(rows)), figsize=(5 * max(1, len(rows)) + 1, 5), squeeze=False)
    tri = mtri.Triangulation(test[:, 0], test[:, 1])
    # drop slivers spanning the non-convex workspace (long edges)
    e = np.max(np.linalg.norm(test[tri.triangles] - test[np.roll(tri.triangles, 1, 1)], axis=2), axis=1)
    tri.set_mask(e > 0.25)
    names = report_mod.row_names(report)
    titles = {**TITLES, 'ceps': f"XCSF policy + {report_mod.optimizer_label(report)}",
              **{r: names[r] for r in ('dagger_tuned', 'wide_tuned')}}
    cs = None
    for ax, r in zip(axes[0], rows):
        cs = ax.tricontourf(tri, np.clip(values[r], lo, hi), levels=np.linspace(lo, hi, 21), cmap='viridis')
        ax.plot(test[:, 0], test[:, 1], '.', color='k', ms=2)
        ax.plot(learn[:, 0], learn[:, 1], 'o', color='w', mec='k', ms=4)
        ax.plot(*forward_kinematics(np.asarray(DEFAULT.q_start)), '*', color='gold', mec='k', ms=14)
        _frame(ax, f"{titles[r]}: mean J {values[r].mean():.2f}")
    if cs is not None:
        fig.colorbar(cs, ax=axes[0].tolist(), label='J (performance)')
    return _save(fig, path)


def ceps_curve(report: dict, path: Path) -> Path | None:
    hist = report.get('ceps_history')
    if not hist:
        return None
    it = np.arange(len(hist))
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(it, [h['best_J'] for h in hist], '-o', ms=3, label='best so far')
    ax.plot(it, [h['mean_J'] for h in hist], '-', label='mean of samples')
    if 'mu_J' in hist[0]:
        ax.plot(it, [h['mu_J'] for h in hist], '--', label='J of the mean')
    name = report_mod.optimizer_label(report)
    ax.set_xlabel(f'{name} iteration')
    ax.set_ylabel('J over the test targets')
    ax.legend()
    ax.set_title(f'{name} learning curve')
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches='tight')
    plt.close(fig)
    return path


def _reaches(report: dict, path: Path) -> Path | None:
    from .reaches import reaches_gif   # it draws with workspace_outline of this module
    return reaches_gif(report, path)


FIGURES = {'fig4_workspace': (fig4_workspace, 'fig4_workspace.png'),
           'fig5_trajectories': (fig5_trajectories, 'fig5_trajectories.png'),
           'fig6_performance': (fig6_performance, 'fig6_performance.png'),
           'ceps_curve': (ceps_curve, 'ceps_curve.png'),
           'reaches': (_reaches, 'reaches.gif')}
"""Every figure: name -> (drawing function (report, path) -> path or None, file name)."""


def draw_all(report: dict, out_dir: Path | str, only: list[str] | None = None) -> list[Path]:
    """Every figure of the report (or those named in `only`, keys of FIGURES) into
    out_dir; returns the paths written."""
    out = Path(out_dir)
    paths = [draw(report, out / name) for key, (draw, name) in FIGURES.items()
             if only is None or key in only]
    return [p for p in paths if p is not None]


def main(argv: list[str] | None = None) -> int:
    """Draw the figures of results/<name>/ again from its report.json."""
    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument('results', type=Path, help='a results directory holding report.json')
    ap.add_argument('--only', action='append', choices=list(FIGURES), default=None,
                    help='draw only this figure (repeatable)')
    args = ap.parse_args(argv)
    try:
        rep = json.loads((args.results / 'report.json').read_text())
        report_mod.validate_report(rep)
    except (OSError, ValueError) as e:
        print(f"figures: {e}", file=sys.stderr)
        return 2
    for p in draw_all(rep, args.results, args.only):
        print(f"[figures] wrote {p}", flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
