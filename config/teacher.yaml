# Parameters of the teacher node (a ROS 2 params file: --ros-args --params-file FILE).
# launch_scripts/run_teacher.sh passes this file; its options (--map, --seed, ...) override it.
# `teacher --help` lists every parameter with its meaning and range.
teacher:
  ros__parameters:
    map_file: ''              # map text file (for its doors); '' = the shipped paper map
    curriculum_file: ''       # curriculum YAML; '' = the shipped curriculum/paper.yaml
    seed: 0                   # root seed; random stages draw doors from its stream DOORS
    trial: 0                  # trial index of the seed streams
    episodes: 0               # episode budget; 0 = the curriculum's `episodes`
    exit_when_done: true      # exit once the budget is spent
    out_dir: ''               # folder for teacher.json at the end ('' = none)
    cpus: ''                  # CPUs for all of this process's threads, e.g. '0' or '1-3';
                              #   '' = the OS decides (run_stack.sh sets it)
    log_period: 10.0          # s between progress lines (0 = none)
    report_timeout: 10.0      # s to wait for the learner's report of an episode, then go on
                              #   without its events (a learner killed before reporting)
    command_topic: command
    stats_topic: episode_stats
    events_topic: learner_events
    status_topic: curriculum_status
