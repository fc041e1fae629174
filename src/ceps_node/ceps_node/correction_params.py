"""Settings of the correction stage (DAgger, issue 19): `dagger_*` keys of the experiment
section, one table (name -> param_table.Spec: default, meaning, range), checked by
ExperimentConfig.validate. Pure: no rclpy."""
from __future__ import annotations

from arm_sim_node.param_table import Spec, check_value

DAGGER_PARAMS: dict[str, Spec] = {
    'dagger_rounds': Spec(0, 'correction rounds after the XCSF training (0: no correction '
                          'stage, no wide_demos row)', 0, 100),
    'dagger_targets': Spec(60, 'episodes per round: the current policy plays one toward each of '
                           'this many targets uniform over the joint box (seeded, never the '
                           'test grid)', 1, 100000),
    'dagger_states': Spec(360, 'visited states QOPS labels per round (spread evenly over the '
                          "round's episodes, uniform over each episode's steps)", 1, 1000000),
    'dagger_budget': Spec(100000, 'QOPS plans (labelled states) at most over all rounds; the '
                          'round that reaches it labels only what is left, later rounds none',
                          1, 10000000),
    'dagger_iterations': Spec(50000, 'XCSF learning iterations per round on the aggregate '
                              '(xcsf_policy ~/learn, learn_iterations)', 1, 100000000),
    'dagger_val_targets': Spec(100, 'validation targets uniform over the joint box on which '
                               "each round's policy J is reported (seeded, never the test grid)",
                               1, 100000),
    'dagger_seed': Spec(0, 'seed of the round targets and their noise, the state subsampling, '
                        'the validation targets and the wide_demos targets', 0, 2 ** 31 - 1),
    'wide_demos': Spec(True, 'also the baseline row wide_demos: XCSF on QOPS demonstrations of '
                       'the learning targets plus as many targets uniform over the joint box as '
                       'the correction stage made QOPS plans, trained for the same iterations'),
    'wide_learning_repeats': Spec(1, 'the wide_demos training set holds the learning '
                                  "targets' demonstrations this many times (1: once, like "
                                  "every wide target's): the demonstrated region's weight in "
                                  "XCSF's sampling", 1, 100),
    'dagger_tune': Spec(False, "also the row dagger_tuned: the ceps node's search (its optimizer "
                        'and settings, as for the +CEPS row) started from the DAgger policy'),
    'wide_tune': Spec(False, "also the row wide_tuned: the same search started from the "
                      'wide_demos policy (needs wide_demos)'),
}


def check_dagger(values: dict) -> None:
    """ValueError naming the first dagger_* setting that does not fit its Spec."""
    for name, spec in DAGGER_PARAMS.items():
        why = check_value(spec, values[name])
        if why:
            raise ValueError(f"experiment.{name} {why}")
    if values['wide_tune'] is True and values['wide_demos'] is not True:
        raise ValueError("experiment.wide_tune needs experiment.wide_demos: true (the search "
                         "starts from the wide_demos policy)")
