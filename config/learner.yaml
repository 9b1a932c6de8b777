# Parameters of the learner node (a ROS 2 params file: --ros-args --params-file FILE).
# launch_scripts/run_learner.sh passes this file; its options (--seed, --learning, ...) override
# it. `learner --help` lists every parameter with its meaning and range. There is no map
# parameter: the learner sees only the percepts on `observation`.
learner:
  ros__parameters:
    seed: 0                   # root seed; Q init and exploration come from its stream AGENT
    trial: 0                  # trial index of the seed streams
    out_dir: ''               # folder for learner.json and learner_policy.npz at exit
    cpus: ''                  # CPUs for all of this process's threads, e.g. '0' or '1-3';
                              #   '' = the OS decides (run_stack.sh sets it)
    compiled_steps: true      # pi's plain steps (first context) in one compiled call; the
                              #   same results; false = Python for every step
    policy_marker_period: 2.0 # s between policy_markers (0 = never)
    log_period: 10.0          # s between progress lines (0 = none)
    idle_log_period: 5.0      # s without an observation before "waiting for the simulator"
    frame_id: map             # frame of the policy markers
    observation_topic: observation
    action_topic: action
    events_topic: learner_events
    policy_topic: policy_markers
    checkpoint_path: ''       # learner checkpoint file ('' = none): Q tables, contingencies,
                              #   stage, RNG state; written atomically (write, then rename),
                              #   the file it replaces kept as <file>.prev
    checkpoint_every: 0       # episodes between checkpoints (after the episode's report);
                              #   0 = only at shutdown
    resume: false             # true: start from checkpoint_path (its .prev if it is truncated
                              #   or corrupt); neither usable -> one-line refusal, exit code 2
    learning_config: ''       # learning parameters file; '' = the shipped learning.yaml
    # Every field of learning_config's `world`, `q_learning` and `repair` sections is a
    # parameter too and defaults to the file's value; set one here to override it, e.g.
    #   q_learning:
    #     epsilon: 0.1
    #   repair:
    #     failure_factor: 3.0
