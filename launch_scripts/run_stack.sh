#!/usr/bin/env bash
# The ROS 2 stack (issue 4): gridworld_sim, learner and teacher as three processes on a
# ROS_DOMAIN_ID of their own (reserved with a lock, so two runs never share one) with
# localhost-only discovery. Runs the whole curriculum, stops every process, prints a per-stage
# summary. Node logs and results (teacher.json, learner.json, sim.json) go to --out.
#   launch_scripts/run_stack.sh [--map F] [--curriculum F] [--seed N] [--trial N] [--learning F]
#                               [--episodes N] [--out DIR] [--domain-id N]
# Defaults: the paper map, config/curriculum/paper.yaml, seed 0, trial 0, config/learning.yaml,
# the curriculum's episode budget, --out results/ros_stack. The per-episode rewards equal
# `prospective-experiment --method prospective --trials 1` with the same seed and inputs.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
HERE="$ROOT/launch_scripts"
OUT="$ROOT/results/ros_stack"
MAP=""; CURRICULUM=""; LEARNING=""; SEED=0; TRIAL=0; EPISODES=""; DOMAIN=""
while [ $# -gt 0 ]; do
  case "$1" in
    --map) MAP="$2"; shift 2 ;;
    --curriculum) CURRICULUM="$2"; shift 2 ;;
    --learning) LEARNING="$2"; shift 2 ;;
    --seed) SEED="$2"; shift 2 ;;
    --trial) TRIAL="$2"; shift 2 ;;
    --episodes) EPISODES="$2"; shift 2 ;;
    --out) OUT="$2"; shift 2 ;;
    --domain-id) DOMAIN="$2"; shift 2 ;;
    -h|--help) sed -n '2,10p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "run_stack.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
for f in "$MAP" "$CURRICULUM" "$LEARNING"; do
  if [ -n "$f" ] && [ ! -f "$f" ]; then echo "run_stack.sh: no such file: $f" >&2; exit 2; fi
done
[ -n "${PROSPECTIVE_REPAIR_SETUP_DONE:-}" ] || "$HERE/setup.sh" >&2
export PROSPECTIVE_REPAIR_SETUP_DONE=1
MAP="$(realpath "${MAP:-$ROOT/config/maps/paper_30x30.txt}")"
CURRICULUM="$(realpath "${CURRICULUM:-$ROOT/config/curriculum/paper.yaml}")"
LEARNING="$(realpath "${LEARNING:-$ROOT/config/learning.yaml}")"
mkdir -p "$OUT"
OUT="$(realpath "$OUT")"
rm -f "$OUT/teacher.json" "$OUT/learner.json" "$OUT/sim.json" "$OUT/pids"

# A domain id no other run holds: the same lock files as prospective_repair.nodes.common.
LOCKS=/tmp/prospective_repair_domains
mkdir -p "$LOCKS"
if [ -z "$DOMAIN" ]; then
  for id in $(shuf -i 10-100); do
    exec 9>"$LOCKS/$id.lock"
    if flock -n 9; then DOMAIN=$id; break; fi
    exec 9>&-
  done
  [ -n "$DOMAIN" ] || { echo "run_stack.sh: no free ROS_DOMAIN_ID in 10-100" >&2; exit 1; }
fi
export ROS_DOMAIN_ID="$DOMAIN" ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST

PIDS=()
stop_all() {  # SIGTERM each node by pid, give it 10 s to write its results, then SIGKILL
  local pid t
  for pid in "${PIDS[@]}"; do kill -TERM "$pid" 2>/dev/null || true; done
  for pid in "${PIDS[@]}"; do
    for t in $(seq 100); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    if kill -0 "$pid" 2>/dev/null; then
      echo "run_stack.sh: pid $pid did not stop; killing it" >&2
      kill -KILL "$pid" 2>/dev/null || true
    fi
    wait "$pid" 2>/dev/null || true
  done
  PIDS=()
}
trap 'stop_all' EXIT
trap 'echo "run_stack.sh: interrupted" >&2; exit 130' INT TERM

echo "run_stack.sh: ROS_DOMAIN_ID=$DOMAIN; map $MAP; curriculum $CURRICULUM; seed $SEED;" \
  "logs and results in $OUT" >&2
start=$(date +%s.%N)
common=(--seed "$SEED" --trial "$TRIAL" --out "$OUT" --domain-id "$DOMAIN")
"$HERE/run_sim.sh" --map "$MAP" --curriculum "$CURRICULUM" --learning "$LEARNING" \
  "${common[@]}" >"$OUT/sim.log" 2>&1 &
SIM=$!; PIDS+=("$SIM")
"$HERE/run_learner.sh" --learning "$LEARNING" "${common[@]}" >"$OUT/learner.log" 2>&1 &
LEARNER=$!; PIDS+=("$LEARNER")
teacher_args=(--map "$MAP" --curriculum "$CURRICULUM" "${common[@]}")
[ -z "$EPISODES" ] || teacher_args+=(--episodes "$EPISODES")
"$HERE/run_teacher.sh" "${teacher_args[@]}" \
  > >(tee "$OUT/summary.txt") 2> >(tee "$OUT/teacher.log" >&2) &
TEACHER=$!; PIDS+=("$TEACHER")
echo "gridworld_sim $SIM learner $LEARNER teacher $TEACHER" > "$OUT/pids"

# Wait for the teacher to finish the curriculum; fail if a node dies first.
while kill -0 "$TEACHER" 2>/dev/null; do
  for pid in "$SIM" "$LEARNER"; do
    if ! kill -0 "$pid" 2>/dev/null; then
      name=$([ "$pid" = "$SIM" ] && echo gridworld_sim || echo learner)
      echo "run_stack.sh: $name (pid $pid) exited early; its log: $OUT/$name.log" >&2
      tail -n 20 "$OUT/$name.log" >&2 || true
      exit 1
    fi
  done
  sleep 0.5
done
rc=0; wait "$TEACHER" || rc=$?
if [ "$rc" -ne 0 ]; then
  echo "run_stack.sh: the teacher exited with $rc; its log: $OUT/teacher.log" >&2
  exit "$rc"
fi
stop_all
end=$(date +%s.%N)
WALL="$(awk -v a="$start" -v b="$end" 'BEGIN {printf "%.1f", b - a}')"
"$ROOT/.venv/bin/python" - "$OUT" "$WALL" <<'EOF'
import json, sys
from pathlib import Path
out, wall = Path(sys.argv[1]), float(sys.argv[2])
t = json.loads((out / 'teacher.json').read_text())
sim = json.loads((out / 'sim.json').read_text()) if (out / 'sim.json').exists() else {}
lr = json.loads((out / 'learner.json').read_text()) if (out / 'learner.json').exists() else {}
conts = (lr.get('summary') or {}).get('contingencies', [])
print(f"contingencies: {len(conts)}" + ''.join(
    f"\n  #{c['index']}: trigger {c['trigger']} rejects {c['reject_value']}, measured "
    f"{c['measured_steps']} steps to restore" for c in conts))
print(f"transport: {sim.get('steps', '?')} steps, {lr.get('observations', '?')} observations, "
      f"sequence gaps {lr.get('gaps', '?')} ({lr.get('missing_observations', '?')} missing), "
      f"repeats {lr.get('duplicates', '?')}, re-sent {sim.get('resent_observations', '?')}")
print(f"wall time {wall:.1f} s for {t['agent_steps']} agent steps "
      f"({t['agent_steps'] / max(wall, 1e-9):.0f} steps/s overall); results in {out}")
ok = t['episodes'] == t['budget'] and lr.get('gaps', 1) == 0
sys.exit(0 if ok else 1)
EOF
