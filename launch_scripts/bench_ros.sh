#!/usr/bin/env bash
# Speed of the ROS 2 stack across processes (issue 4 item 5): gridworld_sim + learner agent steps
# per second on the paper map, beside a bare rclpy ping-pong of the same message sizes between two
# processes (same QoS, EventsExecutor and spin loop), alternated in one run, in four placements
# (pinned to one core or not, with or without config/fastdds_profile.xml). Each pair runs on a
# reserved ROS_DOMAIN_ID with localhost discovery. Prints exactly one JSON object on stdout;
# setup and progress go to stderr. Also the `ros` part of bench.sh.
#   launch_scripts/bench_ros.sh [--steps N] [--repeats R] [--configs LIST] [--cpu N] [--map F]
#                               [--timeout S]          (--help: what each means)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
[ -n "${PROSPECTIVE_REPAIR_SETUP_DONE:-}" ] || "$ROOT/launch_scripts/setup.sh" >&2
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
cd "$ROOT"
exec "$ROOT/.venv/bin/python" -m prospective_repair.cli.bench_ros "$@"
