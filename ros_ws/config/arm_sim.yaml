# Parameters of the arm_sim node (src/arm_sim_node/README.md). Keyed `/**/arm_sim` (any
# namespace), so the same file serves a namespaced worker (`-r __ns:=/w0`).
#   ros_ws/ros2run arm_sim_node arm_sim --ros-args --params-file ros_ws/config/arm_sim.yaml
/**/arm_sim:
  ros__parameters:
    mode: realtime        # realtime | lockstep
    noise_std: 0.02       # multiplicative activation noise (std), next episode on
    seed: 0               # episode k of the single arm uses episode_keys(seed, k)
    horizon: 1000         # steps per episode at most
    rate_hz: 500.0        # real-time stepping rate [Hz]
    watchdog_s: 0.25      # real time: no command for this long -> zero activation (0: off)
    rt_priority: 20       # real time: SCHED_FIFO priority of the stepping thread (0: normal)
    markers_rate_hz: 30.0 # arm/markers rate [Hz] (0: off); nothing computed without a subscriber
    goal_x: -0.059        # initial Cartesian goal [m] (.nan: none)
    goal_y: 0.44
