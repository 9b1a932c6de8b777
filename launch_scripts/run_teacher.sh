#!/usr/bin/env bash
# Start the teacher node alone (issue 4); run_sim.sh and run_learner.sh start the other two, so
# the nodes can run in three terminals; run_stack.sh starts all three.
#   launch_scripts/run_teacher.sh [--map F] [--curriculum F] [--seed N] [--trial N]
#                                 [--episodes N] [--out DIR] [--domain-id N] [--cpus LIST]
#                                 [-- MORE_ROS_ARGS...]
# The node reads config/teacher.yaml, then the options above as -p overrides, then anything
# after `--` (e.g. `-- -p log_period:=2.0`). ROS_DOMAIN_ID: --domain-id, else $ROS_DOMAIN_ID,
# else 42; discovery stays on localhost. It exits when the episode budget is spent.
# --cpus LIST pins the node's threads ('0', '0,1', '1-3'; the cpus parameter). Fast DDS reads
# config/fastdds_profile.xml unless FASTRTPS_DEFAULT_PROFILES_FILE is set.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
NODE=teacher
params=()
while [ $# -gt 0 ]; do
  case "$1" in
    --map) params+=(-p "map_file:=$(realpath "$2")"); shift 2 ;;
    --curriculum) params+=(-p "curriculum_file:=$(realpath "$2")"); shift 2 ;;
    --seed) params+=(-p "seed:=$2"); shift 2 ;;
    --trial) params+=(-p "trial:=$2"); shift 2 ;;
    --episodes) params+=(-p "episodes:=$2"); shift 2 ;;
    --out) mkdir -p "$2"; params+=(-p "out_dir:=$(realpath "$2")"); shift 2 ;;
    --domain-id) export ROS_DOMAIN_ID="$2"; shift 2 ;;
    --cpus) [ -z "$2" ] || params+=(-p "cpus:=$2"); shift 2 ;;
    --) shift; params+=("$@"); break ;;
    -h|--help) sed -n '2,11p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "run_teacher.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
[ -n "${PROSPECTIVE_REPAIR_SETUP_DONE:-}" ] || "$ROOT/launch_scripts/setup.sh" >&2
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-42}" ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# Fast DDS tuned for the lock step (config/fastdds_profile.xml), unless a profile is set.
export FASTRTPS_DEFAULT_PROFILES_FILE="${FASTRTPS_DEFAULT_PROFILES_FILE:-$ROOT/config/fastdds_profile.xml}"
if [ -x "$ROOT/.venv/bin/$NODE" ]; then cmd=("$ROOT/.venv/bin/$NODE")
else cmd=("$ROOT/.venv/bin/python" -m "prospective_repair.nodes.$NODE"); fi
echo "$NODE: ROS_DOMAIN_ID=$ROS_DOMAIN_ID, localhost discovery, Fast DDS profile" \
  "$FASTRTPS_DEFAULT_PROFILES_FILE" >&2
exec "${cmd[@]}" --ros-args --params-file "$ROOT/config/$NODE.yaml" "${params[@]}"
