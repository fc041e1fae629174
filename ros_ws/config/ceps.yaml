# Parameters of the ceps node (src/ceps_node/README.md): the paper's CEPS preset.
#   ros_ws/ros2run ceps_node ceps --ros-args --params-file ros_ws/config/ceps.yaml \
#       -p population_file:=results/paper/xcsf_population.npz
# Workers: arm_sim (mode lockstep) + xcsf_policy (use_generation true, same population
# file) per namespace, e.g. /w0, /w1.
ceps:
  ros__parameters:
    optimizer: ceps        # ceps (Algorithm 1) | sep_cma (separable CMA-ES, `cma`) | gradient
    T: 40                  # iterations
    N: 100                 # parameter samples per iteration
    M: 121                 # trials per sample (one episode per test target)
    rho: 0.01              # elite proportion: max(1, round(rho N)) = 1 elite
    sigma0_sq: 0.01        # initial variance sigma_0^2
    sigma_bar_sq: 0.01     # added noise sigma_bar^2 (the new variance with one elite)
    elite_spread: std      # std (as printed) | var (noisy CE); equal for one elite
    common_noise: false    # true: every sample of an iteration meets the same noise
    final: best            # policy saved: best (so far, the paper's) | mean (of the final
                           # distribution) | select (replayed candidates) | auto (gradient: select)
    H: 1000                # horizon [steps], set on every worker's arm_sim
    noise_std: 0.02        # activation noise std, set on every worker's arm_sim
    seed: 0                # run seed: sample seeds and episode noise per iteration
    targets: test          # test (121 grid) | learning (100)
    population_file: ''    # XCSF population to start from (required)
    output_dir: results/ceps
    checkpoint: ''         # '' = <output_dir>/checkpoint.npz
    resume: true           # continue from the checkpoint when it fits the config
    workers: ['']          # [''] = discover namespaces with arm_sim + xcsf_policy
    timeout_s: 600.0       # share not answered in this time -> re-queued to the others
    ready_timeout_s: 30.0  # time for a worker to load a generation
    configure_workers: true
