# Parameters of the gridworld_sim node (a ROS 2 params file: --ros-args --params-file FILE).
# launch_scripts/run_sim.sh passes this file; its options (--map, --seed, ...) override it.
# `gridworld_sim --help` lists every parameter with its meaning and range.
gridworld_sim:
  ros__parameters:
    map_file: ''              # map text file; '' = the shipped paper map (maps/paper_30x30.txt)
    curriculum_file: ''       # curriculum YAML: names the stages, bounds a command's stage index;
                              #   '' = any stage index >= 0 is accepted
    seed: 0                   # root seed; the indicator layout comes from its stream LAYOUT
    trial: 0                  # trial index of the seed streams
    wait_for_command: true    # each episode waits for its command (false: reuse the last one)
    buttons_live: false       # buttons before any command arrives (wait_for_command false)
    resend_timeout: 1.0       # s without an answer before the last message is re-sent
    marker_rate: 10.0         # world_markers per second at most (0 = never)
    observation_sample_rate: 10.0  # copies of the observation on observation_sampled per
                              #   second at most, for viewers (foxglove_view); 0 = never
    log_period: 10.0          # s between progress lines (0 = none)
    stop_after_steps: 0       # exit after this many agent steps (0 = never; for benches)
    out_dir: ''               # folder for sim.json at exit ('' = none)
    cpus: ''                  # CPUs for all of this process's threads, e.g. '0' or '1-3';
                              #   '' = the OS decides (run_stack.sh sets it)
    compiled_steps: true      # steps within an episode in one compiled call; the same
                              #   results; false = Python for every step
    frame_id: map             # frame of the map and the markers
    observation_topic: observation
    action_topic: action
    command_topic: command
    stats_topic: episode_stats
    map_topic: map
    markers_topic: world_markers
    observation_sample_topic: observation_sampled
    learning_config: ''       # learning parameters file; '' = the shipped learning.yaml
    # Every field of learning_config's `world` section is a parameter too and defaults to the
    # file's value; set one here to override it, e.g.
    #   world:
    #     step_cap: 2000
