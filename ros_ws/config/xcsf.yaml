# Parameters of the xcsf_policy node (src/xcsf_policy_node/README.md lists them all).
# Load with: ros_ws/ros2run xcsf_policy_node xcsf_policy --ros-args --params-file ros_ws/config/xcsf.yaml
/**/xcsf_policy:
  ros__parameters:
    population_file: ''          # loaded at start-up if set; ~/save writes, ~/load reads it
    dataset_file: ''             # QOPS demonstrations that ~/train learns
    start_active: true
    use_generation: false        # CEPS workers: true
    train_iterations: 100000     # the paper's preset
    train_max_size: 6400
    train_beta: 1.0
    train_epsilon0: 0.01
    train_seed: 0
    train_runs: 1                # runs merged into one population (1: the paper)
    train_candidates: 0          # > train_runs: runs learned, the merge chosen in closed loop
    select_targets: 500          # validation targets, uniform over 2 sd of the dataset's targets
    select_draws: 1
    select_finalists: 4
    select_seed: 1
    select_noise_std: 0.02
    support_radii: [0.0]         # the policy acts everywhere (the paper); several radii: the best on
    support_targets: 300         #   workspace validation targets (support.py, normalised input units)
    labels_file: ''              # QOPS-labelled states (qops_labels .npz) ~/learn adds to dataset_file
    learn_iterations: 50000      # ~/learn: further iterations of the installed population
    learn_seed: 0
    progress_every: 5000
