#!/usr/bin/env bash
# What the live Foxglove view costs the lock step (issue 14): gridworld_sim + learner agent steps
# per second on the paper map, pinned to one core as run.sh places them, alternately without and
# with foxglove_view (on the other cores) and a WebSocket viewer subscribed to every channel.
# Each run has its own ROS_DOMAIN_ID with localhost discovery. Prints one JSON object on stdout
# (medians, every repeat, the on/off ratio; target at least 0.95); progress goes to stderr.
#   launch_scripts/bench_foxglove.sh [--steps N] [--repeats R] [--cpu N] [--map F] [--timeout S]
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
[ -n "${PROSPECTIVE_REPAIR_SETUP_DONE:-}" ] || "$ROOT/launch_scripts/setup.sh" >&2
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
cd "$ROOT"
exec "$ROOT/.venv/bin/python" -m prospective_repair.cli.bench_foxglove "$@"
