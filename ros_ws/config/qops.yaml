# Parameters of the qops node (src/qops_node/README.md). Keyed by node name, so the same
# file serves a namespaced worker (`-r __ns:=/w0` keeps the node name qops).
#   ros_ws/ros2run qops_node qops --ros-args --params-file ros_ws/config/qops.yaml
qops:
  ros__parameters:
    # planner (duration search over these movement durations, in 2 ms steps)
    durations: [40, 50, 60, 70, 80, 90, 100, 115, 130, 150, 175, 200, 240, 300]
    replan_durations: [10, 20, 40, 70, 110, 160, 250]
    w_pos: 100000.0       # terminal weight on (distance - aim_radius)^2 [1/m^2]
    aim_radius: 0.004     # terminal distance left free of cost [m] (reach radius: 0.01)
    w_vel: 0.0            # terminal |qdot|^2 weight: 0 = pass through the target
    w_lim: 1000.0         # penalty on joints past their bounds
    max_iter: 100         # iLQR iterations per problem at most
    u_init: 0.05          # initial guess: constant activation
    # single-arm control
    replan_deviation: 0.3 # re-plan when a joint is this far off the plan [rad]
    sim_mode: auto        # auto | realtime | lockstep
    start_active: true    # drive the arm from start-up (else ~/active true)
    horizon: 1000         # episode horizon [steps] (batch plans are kept this long)
    # ~/plan_targets and ~/record_demonstrations
    target_set: learning  # test (121) | learning (100) | custom (targets_xy)
    targets_xy: [0.0, 0.45]
    learning_seed: 0
    plans_file: qops_plans.npz
    dataset_file: ''      # '' = demos_<target_set>.npz
    bag_dir: ''           # '' = no bag; else an MCAP bag directory (must not exist)
    record_seed: 0        # noise seed of the recorded batch (episode ids 0..n-1)
    record_repeats: 1     # executions per target (episode id r * targets + i)
    record_timeout_s: 600.0
    # ~/label/request (DAgger labels)
    label_trajectory_stride: 0   # > 0: also every k-th step of each label's plan on ~/label/trajectories
    # scheduling
    rt_priority: 10       # SCHED_FIFO priority of the executor thread (the controller) while active; 0 = normal
