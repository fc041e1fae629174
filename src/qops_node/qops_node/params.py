"""Parameters of the qops node: one table (name -> default, description, range) + validation.

Pure (no rclpy at import): `validate` is used by the node's set-parameters callback and
by tests; `settings_from` builds the PlannerSettings of the current values.
"""
from __future__ import annotations

import numpy as np

from arm_sim_node.param_table import Spec, check_value, declare_table
from arm_sim_node.task import TargetSet, learning_targets, targets_from_xy, test_targets

from .planner import PlannerSettings

_D = PlannerSettings()
TARGET_SETS = ('test', 'learning', 'custom')




PARAMS: dict[str, Spec] = {
    'durations': Spec([int(v) for v in _D.durations],
                      'candidate movement durations of the duration search [steps of 2 ms]', 1, 1000),
    'replan_durations': Spec([int(v) for v in _D.replan_durations],
                             'durations tried when re-planning during execution [steps]', 1, 1000),
    'w_pos': Spec(_D.w_pos, 'terminal weight on (end-effector distance - aim_radius)^2 [1/m^2]',
                  1e-3, 1e12),
    'aim_radius': Spec(_D.aim_radius, 'terminal distance left free of cost [m]', 0.0, 0.0099),
    'w_vel': Spec(_D.w_vel, 'terminal weight on |qdot|^2 (0: pass through the target)', 0.0, 1e6),
    'w_lim': Spec(_D.w_lim, 'penalty weight on joints past their bounds', 1e-3, 1e12),
    'max_iter': Spec(_D.max_iter, 'iLQR iterations at most per problem', 1, 10000),
    'u_init': Spec(_D.u_init, 'initial guess: constant activation of every muscle', 0.0, 1.0),
    'replan_deviation': Spec(0.3, 'single arm: re-plan when a joint is this far from the '
                             'plan [rad]', 1e-3, 10.0),
    'sim_mode': Spec('auto', "single arm: 'realtime' plans ahead of the running arm (from its "
                     "predicted state), 'lockstep' plans from the state itself, 'auto' detects a "
                     "running arm (time advancing without our commands)",
                     choices=('auto', 'realtime', 'lockstep')),
    'horizon': Spec(1000, 'episode horizon [steps] (batch plans are kept this long)', 1, 100000),
    'start_active': Spec(True, 'drive the arm from start-up (else wait for ~/active true)'),
    'target_set': Spec('learning', "targets of ~/plan_targets and ~/record_demonstrations: "
                       "'test' (121), 'learning' (100) or 'custom' (targets_xy)",
                       choices=TARGET_SETS),
    'targets_xy': Spec([0.0, 0.45], "custom targets, flat [x0, y0, x1, y1, ...] [m]"),
    'learning_seed': Spec(0, 'seed of the learning targets', 0, 2 ** 31 - 1),
    'plans_file': Spec('qops_plans.npz', 'file ~/plan_targets writes (.npz, schema qops_plans)'),
    'dataset_file': Spec('', "file ~/record_demonstrations writes ('' = demos_<target_set>.npz)"),
    'bag_dir': Spec('', "also write the recorded trajectories as an MCAP bag here ('' = no bag)"),
    'record_seed': Spec(0, 'noise seed of the recorded batch (episode ids 0..n-1)', 0, 2 ** 31 - 1),
    'record_repeats': Spec(1, 'executions of each target\'s plan in a recording: episode id '
                           'r * targets + i is repeat r of target i (noise episode_keys(record_seed, '
                           'id)); set arm_sim noise_std higher (e.g. 0.2) for exploratory demos',
                           1, 1000),
    'record_timeout_s': Spec(600.0, 'give up a recording after this long [s]', 1.0, 86400.0),
    'label_trajectory_stride': Spec(0, '~/label/request: also publish every k-th step of each '
                                    'plan from a labelled state on ~/label/trajectories (0: only '
                                    'the first action, on ~/label/result)', 0, 1000),
    'rt_priority': Spec(10, 'SCHED_FIFO priority of the executor thread, which runs the '
                        'controller, while active (1-99, below arm_sim\'s 19-20; 0 = normal '
                        'scheduling; falls back to normal if not permitted). Planning threads '
                        'and an inactive node stay normal',
                        0, 99),
}


def validate(values: dict, only: list[str] | None = None) -> dict[str, str]:
    """Errors {name: reason} of parameter values (all, or those in `only`)."""
    errors: dict[str, str] = {}
    for name in (only if only is not None else list(PARAMS)):
        if name not in PARAMS:
            continue
        spec, v = PARAMS[name], values.get(name)
        if (err := check_value(spec, v)):
            errors[name] = err
        elif name == 'targets_xy' and (len(v) % 2 or not all(abs(a) < 1.0 for a in v)):
            errors[name] = f"must be [x, y, ...] pairs of finite floats (|v| < 1 m), got {list(v)}"
    if not errors:
        try:
            settings_from(values)
        except (ValueError, TypeError) as e:
            errors['planner'] = str(e)
    return errors


def settings_from(values: dict) -> PlannerSettings:
    """PlannerSettings of the parameter values (missing ones: defaults)."""
    get = lambda k: values.get(k, PARAMS[k].default)  # noqa: E731
    return PlannerSettings(durations=tuple(int(v) for v in get('durations')),
                           replan_durations=tuple(int(v) for v in get('replan_durations')),
                           w_pos=float(get('w_pos')), aim_radius=float(get('aim_radius')),
                           w_vel=float(get('w_vel')), w_lim=float(get('w_lim')),
                           max_iter=int(get('max_iter')), u_init=float(get('u_init')))


def declare_all(node) -> tuple[dict, dict[str, str]]:
    """Declare every parameter (param_table.declare_table); returns (values, errors of
    refused overrides and of the start-up values)."""
    values, errors = declare_table(node, PARAMS)
    return values, {**errors, **validate(values)}


def targets_from(values: dict) -> TargetSet:
    """The target set named by `target_set` ('custom': `targets_xy`; raises ValueError if
    one is unreachable)."""
    name = values.get('target_set', PARAMS['target_set'].default)
    if name == 'test':
        return test_targets()
    if name == 'learning':
        return learning_targets(int(values.get('learning_seed', 0)))
    return targets_from_xy(np.reshape(values.get('targets_xy'), (-1, 2)))
