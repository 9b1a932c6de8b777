# Parameters of the recorder node (a ROS 2 params file: --ros-args --params-file FILE).
# `recorder --help` (or python -m prospective_repair.nodes.recorder --help) lists every
# parameter with its meaning and range. The bag follows the rosbag2 MCAP layout.
recorder:
  ros__parameters:
    output: ''                # bag file; '' = <bags_dir>/<run_id>.mcap
    cpus: ''                  # CPUs for all of this process's threads, e.g. '0' or '1-3';
                              #   '' = the OS decides (run_stack.sh sets it)
    bags_dir: ''              # '' = the checkout's bags/ (git ignores all but sample*.mcap)
    run_id: ''                # '' = run_YYYY_MM_DD-HH_MM_SS
    # The project's topics (relative names; their types and QoS are fixed by the nodes).
    topics: observation,action,command,episode_stats,learner_events,curriculum_status,
      map,world_markers,policy_markers
    chunk_size: 262144        # bytes of uncompressed messages per chunk: a SIGKILL loses at
                              #   most the open chunk (at most this many bytes of messages)
    compression: zstd         # zstd, lz4 or none (rosbag2's zstd_fast preset compresses too)
    flush_period: 1.0         # s: a chunk that is not full is written after this long anyway,
                              #   so a SIGKILL also loses at most this much time of messages
    queue_depth: 0            # 0 = KEEP_ALL subscriptions (nothing dropped on this side);
                              #   N = KEEP_LAST N
    max_queue_mb: 256.0       # MiB taken but not yet written (disk behind) before it pauses taking
    overwrite: false          # false: refuse to start if the bag file exists
    drain_time: 0.3           # s of quiet on SIGINT/SIGTERM before the bag is finished (max 1 s)
    log_period: 10.0          # s between progress lines (0 = none)
    ready_topics: ''          # e.g. observation,action: log 'ready: ...' once each has a
                              #   publisher (run_stack.sh sets it and waits for that line)
