#!/usr/bin/env bash
# Speed, measured in one run. Prints exactly one JSON object on stdout, {"core": ..., "ros": ...};
# setup and progress go to stderr.
# - core (SPEC section 7, issue 2): the Q-learning kernel against a plain C loop (bench/qloop.c,
#   gcc -O2) and a textbook Python learner, on one pinned core, and the wall time of
#   `prospective-experiment --method flat-full --trials 100 --episodes 30000` on all cores.
# - ros (issue 4): gridworld_sim + learner steps per second across processes, beside a bare
#   rclpy ping-pong of the same message sizes, in the same run, placed as run.sh places them and
#   three other ways (launch_scripts/bench_ros.sh, which runs this part alone).
#   launch_scripts/bench.sh                 # both parts (about six minutes)
#   launch_scripts/bench.sh --quick         # core: 10 trials, extrapolated; ros: one repeat
#   launch_scripts/bench.sh --core-only | --ros-only
# --steps N, --repeats R, --configs LIST and --cpu-ros N go to the ros part; every other option
# to the core part (see `prospective-bench --help`).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
CORE=1; ROS=1; core_args=(); ros_args=()
while [ $# -gt 0 ]; do
  case "$1" in
    --core-only) ROS=0; shift ;;
    --ros-only) CORE=0; shift ;;
    --quick) core_args+=(--quick); ros_args+=(--repeats 1 --steps 10000); shift ;;
    --steps|--repeats|--configs) ros_args+=("$1" "$2"); shift 2 ;;
    --cpu-ros) ros_args+=(--cpu "$2"); shift 2 ;;
    -h|--help) sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) core_args+=("$1"); shift ;;
  esac
done
if [ "$CORE" = 0 ] && [ "$ROS" = 0 ]; then
  echo "bench.sh: --core-only and --ros-only exclude each other" >&2; exit 2
fi
"$ROOT/launch_scripts/setup.sh" >&2
export PROSPECTIVE_REPAIR_SETUP_DONE=1
cd "$ROOT"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
echo '{}' > "$TMP/core.json"; echo '{}' > "$TMP/ros.json"
if [ "$CORE" = 1 ]; then
  "$ROOT/.venv/bin/python" -m prospective_repair.cli.bench "${core_args[@]}" > "$TMP/core.json"
fi
if [ "$ROS" = 1 ]; then
  "$ROOT/launch_scripts/bench_ros.sh" "${ros_args[@]}" > "$TMP/ros.json"
fi
"$ROOT/.venv/bin/python" - "$TMP/core.json" "$TMP/ros.json" "$CORE" "$ROS" <<'EOF'
import json, sys
core, ros = (json.load(open(p)) for p in sys.argv[1:3])
out = {}
if sys.argv[3] == '1':
    out['core'] = core
if sys.argv[4] == '1':
    out['ros'] = ros
print(json.dumps(out, indent=1))
EOF
