#!/usr/bin/env bash
# The main job: the ROS 2 stack (gridworld_sim, teacher, learner as three processes on their own
# ROS_DOMAIN_ID, localhost-only discovery) runs the whole paper curriculum on the paper map,
# stops every process and prints a per-stage summary. Accepts --map, --curriculum, --seed, --out
# (and the other flags of run_stack.sh, see launch_scripts/run_stack.sh --help).
# The batch experiments (100 trials in minutes) are launch_scripts/reproduce_paper.sh.
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
exec "$HERE/run_stack.sh" "$@"
