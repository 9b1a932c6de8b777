#!/usr/bin/env bash
# Start the learner node alone (issue 4); run_sim.sh and run_teacher.sh start the other two, so
# the nodes can run in three terminals; run_stack.sh starts all three.
#   launch_scripts/run_learner.sh [--seed N] [--trial N] [--learning F] [--out DIR]
#                                 [--domain-id N] [--cpus LIST] [--checkpoint F] [--checkpoint-every N]
#                                 [--resume] [-- MORE_ROS_ARGS...]
# It takes no map: it sees only the percepts the simulator publishes. The node reads
# config/learner.yaml, then the options above as -p overrides, then anything after `--`
# (e.g. `-- -p q_learning.epsilon:=0.05`). ROS_DOMAIN_ID: --domain-id, else $ROS_DOMAIN_ID,
# else 42; discovery stays on localhost. The node runs in the foreground (exec) until Ctrl-C.
# --checkpoint F saves the learner to F every --checkpoint-every episodes (0 = only at exit);
# --resume starts from F (exit code 2 if it and F.prev are unusable).
# --cpus LIST pins the node's threads ('0', '0,1', '1-3'; the cpus parameter). Fast DDS reads
# config/fastdds_profile.xml unless FASTRTPS_DEFAULT_PROFILES_FILE is set.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
NODE=learner
params=()
while [ $# -gt 0 ]; do
  case "$1" in
    --seed) params+=(-p "seed:=$2"); shift 2 ;;
    --trial) params+=(-p "trial:=$2"); shift 2 ;;
    --learning) params+=(-p "learning_config:=$(realpath "$2")"); shift 2 ;;
    --out) mkdir -p "$2"; params+=(-p "out_dir:=$(realpath "$2")"); shift 2 ;;
    --domain-id) export ROS_DOMAIN_ID="$2"; shift 2 ;;
    --cpus) [ -z "$2" ] || params+=(-p "cpus:=$2"); shift 2 ;;
    --checkpoint) params+=(-p "checkpoint_path:=$(realpath -m "$2")"); shift 2 ;;
    --checkpoint-every) params+=(-p "checkpoint_every:=$2"); shift 2 ;;
    --resume) params+=(-p "resume:=true"); shift ;;
    --map|--curriculum)
      echo "run_learner.sh: the learner takes no $1: it sees only the percepts the simulator" \
        "publishes (give $1 to run_sim.sh / run_teacher.sh)" >&2; exit 2 ;;
    --) shift; params+=("$@"); break ;;
    -h|--help) sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "run_learner.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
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
