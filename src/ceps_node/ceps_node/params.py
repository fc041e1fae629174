"""Parameters of the ceps node: one table (default, range, meaning) and a pure validator."""
from __future__ import annotations

from dataclasses import fields
from pathlib import Path

from arm_sim_node.param_table import Spec, check_value, declare_table

from .optimizers import ACCEPTS, CRITERIA, FINALS, OPTIMIZERS, STEP_RULES, CEPSConfig




PARAMS: dict[str, Spec] = {
    'optimizer': Spec('ceps', "'ceps' (Algorithm 1), 'sep_cma' (separable CMA-ES) or "
                      "'gradient' (Adam on the surrogate's gradient through the closed loop)",
                      choices=OPTIMIZERS),
    'T': Spec(40, 'iterations', 1, 10_000),
    'N': Spec(100, 'parameter samples per iteration', 2, 10_000),
    'M': Spec(121, 'trials per sample: trial j aims at target (j n) // M of the target set',
              1, 100_000),
    'rho': Spec(0.01, 'proportion of elite samples (n_elite = max(1, round(rho N)))', 1e-9, 1.0),
    'sigma0_sq': Spec(0.01, 'initial variance sigma_0^2 of every parameter', 1e-12, 1e6),
    'sigma_bar_sq': Spec(0.01, 'additional noise sigma_bar^2 added to the elite spread',
                         0.0, 1e6),
    'elite_spread': Spec('std', "'std' (as printed in Algorithm 1) or 'var' (noisy CE)",
                         choices=('std', 'var')),
    'eval_mean': Spec(True, 'also evaluate the mean mu_t each iteration (M more episodes): '
                      'it competes for the best policy so far, not for the elite'),
    'common_noise': Spec(False, 'every sample of an iteration meets the same activation '
                         'noise on trial j (common random numbers)'),
    'final': Spec('auto', "policy saved at the end: 'best' (best evaluated so far, the "
                  "paper's), 'mean' (the final sampling distribution's mean), 'select' (the "
                  "best of select_candidates on select_draws fresh draws) or 'auto' ('select' "
                  "for the gradient optimizer, 'best' for the others)", choices=FINALS),
    'select_candidates': Spec(5, "policies kept for final 'select' (each iteration's best, "
                              'the best by J on their own draw)', 1, 100),
    'select_draws': Spec(5, "final 'select': noise draws of every trial each candidate "
                         'plays after the search', 1, 100),
    'patience': Spec(0, 'stop before T once this many iterations in a row found no new best '
                     'policy (0: never)', 0, 10_000),
    'step_rule': Spec('distill', "gradient: 'distill' (each target's own line search, the "
                      "steps distilled into one population), 'line' (line search on J along "
                      "the normalised gradient, 4 steps) or 'adam'", choices=STEP_RULES),
    'step0': Spec(0.1, 'gradient, line: first step length; distill: each target\'s step '
                  'along its own gradient, times 0.25-2 [weight-space norm]', 1e-9, 1e6),
    'step_min': Spec(0.0, 'gradient, line: floor of the step length (0: none; <= step0) '
                     '[weight-space norm]', 0.0, 1e6),
    'lr': Spec(1e-3, "gradient, adam: step size at iteration 0 (cosine decay to lr/10 at T)",
               1e-12, 10.0),
    'w_dist': Spec(1.0, "gradient: the surrogate's distance cost [J per m per step]", 0.0, 1e6),
    'w_close': Spec(1000.0, "gradient: the surrogate's cost of the closest approach, "
                    "w_close min_t d [J per m] (0: none)", 0.0, 1e6),
    'decay': Spec(1.0, 'gradient: adjoint decay per step back (1: the exact gradient; d < 1: '
                  'credit reaches back ~1/(1-d) steps)', 0.0, 1.0),
    'leak': Spec(0.1, 'gradient: pseudo-gradient through the activation clip at 0 and 1, this '
                 'times the unclipped one (0: the exact gradient)', 0.0, 1.0),
    'criterion': Spec('protect', "gradient: 'protect' (no update direction against a target "
                      "reached this iteration) or 'sum' (the plain summed gradient)",
                      choices=CRITERIA),
    'accept': Spec('mean', "gradient, line and distill: step taken (distill: the scale of "
                   "the shared step): 'mean' (best variant by mean J) or 'protect' (best whose "
                   "trials mu reached keep their mean J)", choices=ACCEPTS),
    'protect_tol': Spec(0.0, "gradient, accept 'protect': mean J the trials mu reached may "
                        'lose in an accepted step [J]', 0.0, 1e6),
    'reached_weight': Spec(1.0, 'gradient, distill: weight of the states of the trials mu '
                           'reached in the distillation (1: all alike)', 1e-6, 1e6),
    'missed_weight': Spec(0.0, 'gradient, distill: weight of the states of the trials mu '
                          'missed whose own line kept mu (0: left out of the distillation)',
                          0.0, 1e6),
    'record_winner': Spec(True, 'gradient, distill: differentiate the winner of the first '
                          'generation of an iteration from its recorded episodes instead of '
                          'playing it again (the same search, M fewer episodes an iteration)'),
    'H': Spec(1000, "horizon [steps]; set on every worker's arm_sim (parameter horizon)",
              1, 1_000_000),
    'noise_std': Spec(0.02, "activation noise std; set on every worker's arm_sim", 0.0, 1.0),
    'seed': Spec(0, 'run seed (sample seeds and episode noise of every iteration)',
                 0, 2 ** 31 - 1),
    'targets': Spec('test', "target set of the trials: 'test' (121) or 'learning' (100)",
                    choices=('test', 'learning')),
    'population_file': Spec('', 'XCSF population file to start from (the workers load the '
                            'same one)'),
    'publish_population': Spec(True, 'publish the bytes of population_file on /ceps/population '
                               '(TRANSIENT_LOCAL) when a run starts, for workers that load it '
                               'from there (xcsf_policy population_topic)'),
    'output_dir': Spec('results/ceps', 'directory of the final population, summary and '
                       'checkpoint'),
    'checkpoint': Spec('', "checkpoint file ('' = <output_dir>/checkpoint.npz)"),
    'resume': Spec(True, 'resume from the checkpoint if it exists (same config, same start)'),
    'workers': Spec([''], "worker namespaces (e.g. ['/w0', '/w1']); empty = discover every "
                    'namespace with an arm_sim and an xcsf_policy node'),
    'timeout_s': Spec(600.0, "a worker's share not answered within this time is re-queued "
                      'to the others [s]', 0.1, 86_400.0),
    'ready_timeout_s': Spec(30.0, 'time for a worker to load a generation [s]', 0.1, 3600.0),
    'no_worker_timeout_s': Spec(60.0, 'with no live worker left, the run waits this long for '
                                'one to come back (e.g. restarted by the launcher), then '
                                'fails with that reason [s]', 0.1, 86_400.0),
    'configure_workers': Spec(True, "set H and noise_std on the workers' arm_sim nodes "
                              'before a run'),
}


def ceps_defaults() -> dict:
    """{name: default} of every ceps parameter (a config's section lies over it)."""
    return {name: spec.default for name, spec in PARAMS.items()}


def validate(values: dict, only: list[str] | None = None) -> dict[str, str]:
    """Errors {name: reason} of parameter values (all, or those named in `only`)."""
    errors: dict[str, str] = {}
    for name in (only if only is not None else list(PARAMS)):
        if name not in PARAMS:
            continue
        spec, v = PARAMS[name], values.get(name)
        if isinstance(spec.default, list):
            if not isinstance(v, (list, tuple)) or not all(isinstance(s, str) for s in v):
                errors[name] = f"must be a list of strings, got {v!r}"
        elif (err := check_value(spec, v)):
            errors[name] = err
    return errors


def search_config(p: dict) -> CEPSConfig:
    """CEPSConfig of validated parameter values (raises ValueError): every field of
    CEPSConfig is the parameter of its name."""
    return CEPSConfig(**{f.name: p[f.name] for f in fields(CEPSConfig)})


def worker_list(p: dict) -> list[str]:
    return ['/' + w.strip('/') for w in p['workers'] if w.strip()]


def checkpoint_path(p: dict) -> Path:
    return Path(p['checkpoint']) if p['checkpoint'] else Path(p['output_dir']) / 'checkpoint.npz'


def declare_all(node) -> tuple[dict, dict[str, str]]:
    """Declare every parameter (param_table.declare_table): (values, override errors)."""
    return declare_table(node, PARAMS)
