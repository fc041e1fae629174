# ros_ws/config/default.yaml with --set experiment.demo_seed=1 experiment.run_ceps=false experiment.name=default_demo1
experiment:
  ros__parameters:
    name: default_demo1
    workers: 2
    learning_seed: 0
    demo_seed: 1
    eval_seed: 7
    run_ceps: false
    figure_targets: 16
    stage_timeout_s: 3600.0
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
/**/xcsf_policy:
  ros__parameters:
    start_active: false
    train_iterations: 100000
    train_max_size: 6400
    train_beta: 1.0
    train_seed: 0
    train_runs: 1
    train_candidates: 8
    select_targets: 500
    select_draws: 1
    support_radii:
    - 0.0
    - 0.1
    - 0.15
    - 0.2
    - 0.3
    support_targets: 300
    progress_every: 10000
/**/ceps:
  ros__parameters:
    optimizer: sep_cma
    T: 8
    N: 8
    M: 121
    rho: 0.125
    sigma0_sq: 1.0e-05
    sigma_bar_sq: 1.0e-05
    final: mean
    H: 1000
    noise_std: 0.02
    seed: 0
    targets: test
    timeout_s: 600.0
