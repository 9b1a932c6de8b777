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
#   launch_scripts/bench.sh --quick         # core: 10 trials, extrapolated; ros: 1 x 10,000 steps
#   launch_scripts/bench.sh --core-only | --ros-only
# --steps N, --repeats R, --configs LIST, --map F, --timeout S and --cpu-ros N go to the ros part
# (see bench_ros.sh --help); every other option to the core part (`prospective-bench --help`).
# A part that fails still leaves the other's results in the JSON (its own is {} or partial);
# the exit code is then that part's.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/launch_scripts/lib/child.sh"  # (kill of this script: its job stops too)
CORE=1; ROS=1; core_args=(); ros_args=()
need() { [ $# -ge 2 ] || { echo "bench.sh: $1 needs a value" >&2; exit 2; }; }
while [ $# -gt 0 ]; do
  case "$1" in
    --core-only) ROS=0; shift ;;
    --ros-only) CORE=0; shift ;;
    --quick) core_args+=(--quick); ros_args=(--repeats 1 --steps 10000 "${ros_args[@]}"); shift ;;
    --steps|--repeats|--configs|--map|--timeout) need "$@"; ros_args+=("$1" "$2"); shift 2 ;;
    --cpu-ros) need "$@"; ros_args+=(--cpu "$2"); shift 2 ;;
    -h|--help) sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) core_args+=("$1"); shift ;;
  esac
done
if [ "$CORE" = 0 ] && [ "$ROS" = 0 ]; then
  echo "bench.sh: --core-only and --ros-only exclude each other" >&2; exit 2
fi
if [ "$CORE" = 0 ] && [ "${#core_args[@]}" -gt 0 ] && [ "${core_args[*]}" != "--quick" ]; then
  echo "bench.sh: ${core_args[*]} would go to the core part, which --ros-only skips" >&2; exit 2
fi
child "$ROOT/launch_scripts/setup.sh" >&2
export PROSPECTIVE_REPAIR_SETUP_DONE=1
cd "$ROOT"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
rc_core=0; rc_ros=0
if [ "$CORE" = 1 ]; then
  child "$ROOT/.venv/bin/python" -m prospective_repair.cli.bench "${core_args[@]}" > "$TMP/core.json" \
    || rc_core=$?
fi
if [ "$ROS" = 1 ]; then
  child "$ROOT/launch_scripts/bench_ros.sh" "${ros_args[@]}" > "$TMP/ros.json" || rc_ros=$?
fi
"$ROOT/.venv/bin/python" - "$TMP" "$CORE" "$ROS" <<'EOF'
import json, os, sys
tmp, parts = sys.argv[1], {'core': sys.argv[2] == '1', 'ros': sys.argv[3] == '1'}
out = {}
for name, wanted in parts.items():
    if wanted:
        path = os.path.join(tmp, f'{name}.json')
        try:
            with open(path, encoding='utf-8') as fh:
                out[name] = json.load(fh)
        except (OSError, ValueError):
            out[name] = {}  # that part failed before printing its JSON; its error is above
print(json.dumps(out, indent=1))
EOF
[ "$rc_core" = 0 ] || exit "$rc_core"
exit "$rc_ros"
