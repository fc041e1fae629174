# Default experiment (`make experiment`): the paper's pipeline at a quick scale (< 10 min
# on 2 cores). Same stages and nodes as paper.yaml; the best of 8 XCSF runs in closed loop, acting
# within its demonstrations' support, and a small policy search.
# ROS 2 parameter file: each node reads its own section; `experiment` is the pipeline's.
experiment:
  ros__parameters:
    name: default            # results/<name>/
    workers: 2               # CEPS evaluation workers /w0, /w1 (arm_sim + xcsf_policy each)
    learning_seed: 0         # seed of the 100 learning targets
    demo_seed: 0             # noise seed of the QOPS demonstration episodes
    eval_seed: 7             # noise seed of the policies' test episodes
    run_ceps: true
    figure_targets: 16       # test targets drawn in Fig. 5 (a 4 x 4 sub-grid)
    stage_timeout_s: 3600.0
    seeds: 3                 # Table 1 over 3 XCSF training seeds (pools 0-7, 8-15, 16-23): over_seeds
    respawn_limit: 3         # a worker process or ceps that dies during CEPS restarts (<= 3 times)
    respawn_delay_s: 1.0
    kill: ''                 # fault injection, off ('/w1/xcsf_policy@2': SIGKILL at iteration 2)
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
    aim_radius: 0.0          # plans aim at the target's centre (planner default 0.004 m)
/**/xcsf_policy:
  ros__parameters:
    start_active: false
    train_iterations: 100000 # the paper's budget (section 3.3)
    train_max_size: 6400
    train_beta: 1.0
    train_seed: 0
    train_runs: 1            # one population ...
    train_candidates: 8      # ... the best of 8 runs (seeds 0-7) by its policy's closed-loop J on
    select_targets: 500      #     500 validation targets uniform over 2 sd of the learning targets
    select_draws: 1          #     (run_selection; the test targets are never used)
    support_radii: [0.0, 0.1, 0.15, 0.2, 0.3]   # beyond the paper: the policy acts within this radius
    support_targets: 300     # of its demonstrations, the best on 300 workspace targets (0: everywhere)
    progress_every: 10000
/**/ceps:
  ros__parameters:
    optimizer: sep_cma       # beyond the paper: at this budget CEPS's best-of-8 picks lucky noise (README)
    T: 8                     # quick: 8 iterations (paper: 40)
    N: 8                     # quick: 8 samples per iteration (paper: 100)
    M: 121                   # one episode per test target, as in the paper
    rho: 0.125               # CEPS only: one elite of 8, as the paper's 1 of 100
    sigma0_sq: 1.0e-5        # beyond the paper: at 0.01 every sample of our ~230k weights is worse than the start policy (src/ceps_node/README.md)
    sigma_bar_sq: 1.0e-5
    final: mean              # the final distribution's mean, not the best single evaluation (winner's curse)
    H: 1000
    noise_std: 0.02
    seed: 0
    targets: test
    timeout_s: 600.0
