# ros_ws/config/paper.yaml with --set ceps.optimizer=gradient ceps.step_rule=distill ceps.patience=10 ceps.final=select ceps.w_close=1000.0 ceps.missed_weight=0.0 experiment.seeds=1 experiment.ceps_seeds=1 experiment.name=miss_s1 xcsf_policy.train_seed=1
experiment:
  ros__parameters:
    name: miss_s1
    workers: 1
    seeds: 1
    ceps_seeds: 1
    learning_seed: 0
    demo_seed: 0
    eval_seed: 7
    run_ceps: true
    figure_targets: 16
    stage_timeout_s: 10800.0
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
/**/xcsf_policy:
  ros__parameters:
    start_active: false
    train_iterations: 100000
    train_max_size: 6400
    train_beta: 1.0
    train_seed: 1
    train_runs: 1
    progress_every: 10000
/**/ceps:
  ros__parameters:
    optimizer: gradient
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
    step_rule: distill
    patience: 10
    final: select
    w_close: 1000.0
    missed_weight: 0.0
