# ros_ws/config/dagger.yaml with --set ceps.step_rule=distill ceps.w_close=1000.0 ceps.missed_weight=0.0 ceps.final=select ceps.patience=10 experiment.dagger_tune=true experiment.name=wide_close_s2 xcsf_policy.train_seed=2
experiment:
  ros__parameters:
    name: wide_close_s2
    workers: 1
    learning_seed: 0
    demo_seed: 0
    eval_seed: 7
    eval_repeats: 10
    run_ceps: false
    figure_targets: 16
    stage_timeout_s: 3600.0
    dagger_rounds: 4
    dagger_targets: 40
    dagger_states: 120
    dagger_budget: 100000
    dagger_iterations: 40000
    dagger_val_targets: 100
    dagger_seed: 0
    wide_demos: true
    dagger_tune: true
    wide_tune: true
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
    aim_radius: 0.0
    label_trajectory_stride: 2
/**/xcsf_policy:
  ros__parameters:
    start_active: false
    train_iterations: 100000
    train_max_size: 6400
    train_beta: 1.0
    train_seed: 2
    train_runs: 1
    train_candidates: 0
    support_radii:
    - 0.0
    progress_every: 10000
/**/ceps:
  ros__parameters:
    optimizer: gradient
    step_rule: distill
    w_close: 1000.0
    missed_weight: 0.0
    final: select
    T: 40
    N: 100
    M: 121
    rho: 0.01
    sigma0_sq: 1.0e-05
    sigma_bar_sq: 1.0e-05
    H: 1000
    noise_std: 0.02
    seed: 0
    targets: test
    timeout_s: 600.0
    patience: 10
