# ros_ws/config/paper.yaml with --set ceps.optimizer=gradient experiment.name=paper_gradient
experiment:
  ros__parameters:
    name: paper_gradient
    workers: 1
    seeds: 5
    ceps_seeds: 3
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
    train_seed: 0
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
