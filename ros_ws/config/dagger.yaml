# DAgger (issue 19): the paper's XCSF settings plus the correction stage, the gradient
# search from its policy (issue 20), then the wide_demos baseline at the same number of QOPS
# plans and the same search from its policy (no search from the paper's XCSF policy).
# `make experiment CONFIG=ros_ws/config/dagger.yaml` -> results/dagger/report.json with
# table1.dagger, table1.dagger_tuned, table1.wide_demos, table1.wide_tuned, noise_averaged,
# dagger_rounds.
# ROS 2 parameter file: each node reads its own section; `experiment` is the pipeline's.
experiment:
  ros__parameters:
    name: dagger
    workers: 1               # no CEPS: one worker /w0 (arm_sim + xcsf_policy) and qops
    learning_seed: 0
    demo_seed: 0
    eval_seed: 7
    eval_repeats: 10         # noise_averaged over 10 draws of every test episode
    run_ceps: false
    figure_targets: 16
    stage_timeout_s: 3600.0
    dagger_rounds: 4         # correction rounds r = 1..4
    dagger_targets: 40       # per round: one policy episode toward each of 40 workspace targets
    dagger_states: 120       # per round: 120 visited states labelled by QOPS (120 plans)
    dagger_budget: 100000    # QOPS plans at most over all rounds (not binding here)
    dagger_iterations: 40000 # per round: XCSF ~/learn iterations on the aggregate
    dagger_val_targets: 100  # per round: val J on 100 workspace targets (never the test grid)
    dagger_seed: 0
    wide_demos: true         # the baseline: demonstrations of 100 + (plans used) targets
    dagger_tune: true        # the ceps section's search, from the DAgger policy: dagger_tuned
    wide_tune: true          # ... and from the wide_demos policy: wide_tuned
/**/arm_sim:
  ros__parameters:
    mode: lockstep
    noise_std: 0.02
    horizon: 1000
    seed: 0
/**/qops:
  ros__parameters:
    horizon: 1000
    record_timeout_s: 1800.0
    aim_radius: 0.0          # plans aim at the target's centre, as in the default experiment
    label_trajectory_stride: 2   # each label's plan, every 2nd step, joins the aggregate
/**/xcsf_policy:
  ros__parameters:
    start_active: false
    train_iterations: 100000 # the paper's budget (section 3.3)
    train_max_size: 6400
    train_beta: 1.0
    train_seed: 0
    train_runs: 1            # one run, the paper's XCSF (no run selection, no support: the
    train_candidates: 0      # corrections are what this config measures)
    support_radii: [0.0]
    progress_every: 10000
/**/ceps:
  ros__parameters:
    optimizer: gradient      # the search results/dagger measured: the line rule, no closest
    step_rule: line          # approach, the best policy (the gradient's defaults before
    w_close: 0.0             # 2026-12-25); results/dagger_distill sets ceps.step_rule=distill
    missed_weight: 1.0       # over them (docs/ceps_node.md)
    final: best
    T: 40
    N: 100
    M: 121
    rho: 0.01
    sigma0_sq: 1.0e-5
    sigma_bar_sq: 1.0e-5
    H: 1000
    noise_std: 0.02
    seed: 0
    targets: test
    timeout_s: 600.0
