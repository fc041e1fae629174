# The paper's protocol (section 3.3): `make experiment CONFIG=ros_ws/config/paper.yaml`.
# XCSF: 100,000 iterations, N = 6,400, beta = 1; CEPS: T = 40, N = 100, M = 121, rho = 0.01.
# ROS 2 parameter file: each node reads its own section; `experiment` is the pipeline's.
experiment:
  ros__parameters:
    name: paper              # results/<name>/
    workers: 1               # CEPS evaluation workers /w0.. (arm_sim + xcsf_policy each; one
                             # pair with 2 numba threads beats two on 2 cores)
    seeds: 5                 # Table 1 over 5 XCSF training seeds (0-4): over_seeds
    ceps_seeds: 3            # the search on the first 3 (12-30 min each here)
    learning_seed: 0         # seed of the 100 learning targets
    demo_seed: 0             # noise seed of the QOPS demonstration episodes
    eval_seed: 7             # noise seed of the policies' test episodes
    run_ceps: true
    figure_targets: 16       # test targets drawn in Fig. 5 (a 4 x 4 sub-grid)
    stage_timeout_s: 10800.0  # CEPS at paper scale takes 30-45 min here
/**/arm_sim:
  ros__parameters:
    mode: lockstep           # the pipeline runs everything as fast as the loop goes
    noise_std: 0.02          # multiplicative muscle noise (std), DESIGN.md 4.3
    horizon: 1000            # H
    seed: 0
/**/qops:
  ros__parameters:
    horizon: 1000
    record_timeout_s: 1800.0
/**/xcsf_policy:
  ros__parameters:
    start_active: false
    train_iterations: 100000 # the paper's budget (section 3.3)
    train_max_size: 6400
    train_beta: 1.0
    train_seed: 0
    train_runs: 1            # one XCSF run, as in the paper
    progress_every: 10000
/**/ceps:
  ros__parameters:
    optimizer: ceps
    T: 40
    N: 100
    M: 121                   # one episode per test target, as in the paper
    rho: 0.01                # one elite of 100
    sigma0_sq: 1.0e-5        # NOT the paper's 0.01: at 0.01 every sample of our 227k weights is
    sigma_bar_sq: 1.0e-5     # far worse than the start policy and CEPS changes nothing (measured
                             # sweep in src/ceps_node/README.md); the paper's run: sigma0_sq: 0.01
    H: 1000
    noise_std: 0.02
    seed: 0
    targets: test
    timeout_s: 600.0
