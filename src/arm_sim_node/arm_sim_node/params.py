"""Parameters of the arm_sim node: one table (name, default, range, meaning) and a validator.

`validate` is pure (used by the node's set-parameters callback, at start-up and by
tests); `declare_all` declares every parameter with a ParameterDescriptor.
"""
from __future__ import annotations

import math

from .param_table import Spec, check_value, declare_table
from .sim_core import validate_goal

MODES = ('realtime', 'lockstep')




PARAMS: dict[str, Spec] = {
    'mode': Spec('realtime', "clock of the single arm: 'realtime' (rate_hz timer, zero-order "
                 "hold of the last command) or 'lockstep' (each command advances one step)",
                 choices=MODES),
    'noise_std': Spec(0.02, 'standard deviation of the multiplicative activation noise '
                      '(applies from the next episode)', 0.0, 1.0),
    'seed': Spec(0, 'noise seed: episode k of the single arm uses episode_keys(seed, k)',
                 0, 2 ** 31 - 1),
    'horizon': Spec(1000, 'steps per episode at most (single arm and batches)', 1, 1_000_000),
    'rate_hz': Spec(500.0, 'real-time stepping rate [Hz] (500 = the 2 ms plant step in '
                    'real time; the simulated step stays 2 ms)', 1.0, 2000.0),
    'watchdog_s': Spec(0.25, 'real-time mode: no command for this long [s] -> zero '
                       'activation, logged once (0 disables)', 0.0, 60.0),
    'rt_priority': Spec(20, 'real-time mode: SCHED_FIFO priority of the stepping thread '
                        '(1-99; 0 = normal scheduling; falls back to normal if not permitted)',
                        0, 99),
    'batch_message_rows': Spec(16384, 'batch mode: a states or result table of more rows goes '
                               'out as several messages of at most this many rows (with the '
                               "project's Fast DDS profile, arm_sim_node.dds, one message of "
                               '12,221 rows is faster than several; with a 512 KiB '
                               'shared-memory segment, the Fast DDS default, use 4096)',
                               1, 1_000_000),
    'batch_states_depth': Spec(100, 'batch mode: history of arm/batch/states (reliable) kept '
                               'for a subscriber behind the lock-step loop, like a recorder; '
                               'set at start-up', 1, 100_000, read_only=True),
    'batch_resend_s': Spec(2.0, 'batch mode: a batch without commands for this long [s] sends '
                           'its states again (a message lost before discovery completed); '
                           '0 = never', 0.0, 3600.0),
    'markers_rate_hz': Spec(30.0, 'arm/markers (visualization_msgs/MarkerArray) rate [Hz] of the '
                            'live arm (0 = off); nothing is computed while nobody subscribes',
                            0.0, 100.0),
    'goal_x': Spec(math.nan, 'initial / new Cartesian goal x [m] (NaN: none)'),
    'goal_y': Spec(math.nan, 'initial / new Cartesian goal y [m] (NaN: none)'),
}


def validate(values: dict, only: list[str] | None = None) -> dict[str, str]:
    """Errors {name: reason} of parameter values (all, or those named in `only`)."""
    errors: dict[str, str] = {}
    for name in (only if only is not None else list(PARAMS)):
        if name not in PARAMS:
            continue
        v = values.get(name)
        err = check_value(PARAMS[name], v)
        if err:
            errors[name] = err
        elif name.startswith('goal_') and math.isinf(v):
            errors[name] = f"must be finite or NaN, got {v!r}"
    gx, gy = values.get('goal_x'), values.get('goal_y')
    touched = only is None or bool({'goal_x', 'goal_y'} & set(only))
    if touched and not errors.keys() & {'goal_x', 'goal_y'} and isinstance(gx, float) \
            and isinstance(gy, float) and math.isfinite(gx) and math.isfinite(gy):
        try:
            validate_goal(gx, gy)
        except ValueError as e:
            errors['goal_x, goal_y'] = str(e)
    return errors


def declare_all(node) -> tuple[dict, dict[str, str]]:
    """Declare every parameter (param_table.declare_table): (values, override errors)."""
    return declare_table(node, PARAMS)
