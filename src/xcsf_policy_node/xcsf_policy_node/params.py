"""Parameters of the xcsf_policy node: one table (name -> default, description, range) and
their validation (pure; used by the node's set-parameters callback and by tests)."""
from __future__ import annotations

from arm_sim_node.param_table import Spec, check_value, declare_table

from .config import XCSFConfig, paper


_P = paper()
PARAMS: dict[str, Spec] = {
    'population_file': Spec('', "population .npz loaded at start-up if set; ~/load reads and "
                            "~/save writes it"),
    'population_topic': Spec('', "topic of population files (std_msgs/UInt8MultiArray, "
                             "TRANSIENT_LOCAL; '/ceps/population': the one the ceps node "
                             "searches, for workers without its files); read at start-up, "
                             "'' = none"),
    'dataset_file': Spec('', 'QOPS demonstrations (.npz, qops_node.dataset) that ~/train learns'),
    'start_active': Spec(True, 'drive the arm from start-up (else wait for ~/active true)'),
    'use_generation': Spec(False, 'batch episode e uses CEPS variant e // M of /ceps/generation'),
    'die_at_iteration': Spec(0, 'fault injection for tests (0 = off): at the first batch '
                             'states of CEPS iteration K (1-based; generation K - 1) under '
                             'use_generation, the process kills itself with SIGKILL after '
                             'die_delay_s, those states unanswered when the delay is 0',
                             0, 10 ** 6),
    'die_delay_s': Spec(0.0, 'seconds from the batch states of die_at_iteration to the kill '
                        '(states meanwhile answered)', 0.0, 3600.0),
    'train_iterations': Spec(_P.iterations, 'XCSF learning iterations of ~/train', 1, 10 ** 8),
    'train_max_size': Spec(_P.max_size, 'N, maximum population size of ~/train', 1, 10 ** 6),
    'train_beta': Spec(_P.beta, 'XCSF learning rate beta of ~/train', 1e-6, 1.0),
    'train_epsilon0': Spec(_P.epsilon0, 'XCSF target error epsilon_0 of ~/train', 1e-9, 10.0),
    'train_seed': Spec(0, 'random seed of ~/train (same seed, same population)', 0, 2 ** 31 - 1),
    'train_runs': Spec(1, 'independent XCSF runs of ~/train (seeds train_seed, train_seed + 1, '
                       '...) merged into one population (1: the paper); with train_candidates: '
                       'the most runs kept', 1, 16),
    'train_candidates': Spec(0, 'runs learned by ~/train (seeds train_seed, ...); above train_runs, '
                             'up to train_runs of them are kept by their policies\' closed-loop J on '
                             'validation targets (run_selection; 0: no selection)', 0, 64),
    'select_targets': Spec(500, 'validation targets of the run selection, uniform over the disc of '
                           '2 sd around the demonstrated targets', 2, 10000),
    'select_finalists': Spec(4, 'best-scoring single runs among which the merge is built', 1, 64),
    'select_draws': Spec(1, 'noise draws of each validation target (run selection and '
                         'support radius)', 1, 100),
    'select_seed': Spec(1, 'seed of the validation targets and of their episodes\' noise',
                        0, 2 ** 31 - 1),
    'select_noise_std': Spec(0.02, 'muscle noise std of the validation episodes (as arm_sim '
                             'noise_std)', 0.0, 1.0),
    'support_radii': Spec([0.0], 'radii of the demonstration support the trained policy acts '
                          'in, in normalised input units (support.py; 0: everywhere, the '
                          'paper); several: the best on support_targets', 0.0, 10.0),
    'support_targets': Spec(300, 'workspace validation targets, uniform over the joint box, on '
                            'which ~/train compares support_radii', 2, 10000),
    'labels_file': Spec('', "states labelled by QOPS (.npz, qops_node.labels schema qops_labels) "
                        "that ~/learn learns with dataset_file's demonstrations ('' = none)"),
    'learn_iterations': Spec(50000, 'further learning iterations of ~/learn on the aggregate '
                             '(the installed population continues)', 1, 10 ** 8),
    'learn_seed': Spec(0, 'random seed of ~/learn (same seed and data, same population)',
                       0, 2 ** 31 - 1),
    'progress_every': Spec(5000, 'iterations between progress reports of ~/train', 1, 10 ** 7),
}


def validate(values: dict, only: list[str] | None = None) -> dict[str, str]:
    """Errors {name: reason} of parameter values (all, or those in `only`)."""
    errors: dict[str, str] = {}
    for name in (only if only is not None else list(PARAMS)):
        if name not in PARAMS:
            continue
        err = check_value(PARAMS[name], values.get(name))
        if err:
            errors[name] = err
    return errors


def declare_all(node) -> tuple[dict, dict[str, str]]:
    """Declare every parameter (param_table.declare_table); returns (values, errors of
    refused overrides and of the start-up values)."""
    values, errors = declare_table(node, PARAMS)
    return values, {**errors, **validate(values)}


def train_config(values: dict) -> XCSFConfig:
    """The paper preset with the node's training parameters."""
    get = lambda k: values.get(k, PARAMS[k].default)  # noqa: E731
    return paper().replace(iterations=int(get('train_iterations')),
                           max_size=int(get('train_max_size')), beta=float(get('train_beta')),
                           epsilon0=float(get('train_epsilon0')))
