#!/usr/bin/env bash
# The ROS 2 stack (issue 4): gridworld_sim, learner and teacher as three processes on a
# ROS_DOMAIN_ID of their own (reserved with a lock, so two runs never share one) with
# localhost-only discovery. Runs the whole curriculum, stops every process, prints a per-stage
# summary. Node logs and results (teacher.json, learner.json, sim.json) go to --out.
#   launch_scripts/run_stack.sh [--map F] [--curriculum F] [--seed N] [--trial N] [--learning F]
#                               [--episodes N] [--out DIR] [--domain-id N]
#                               [--bag FILE | --no-record] [--cpu N | --no-pin]
#                               [--foxglove PORT]
# The recorder (issue 5) records every topic to bags/run_YYYY_MM_DD-HH_MM_SS.mcap (or --bag
# FILE, which must not exist yet); --no-record runs without it. Sim, learner and recorder start
# first, the teacher once the recorder logs that it matched their publishers; at the end the
# nodes stop, then the recorder (SIGTERM: it finishes the MCAP), then prospective-analyze
# summarises the bag (learning curve: --out/learning_curve_bag.png). Ctrl-C / SIGTERM stops
# everything the same way.
# Placement: gridworld_sim and learner share one core (--cpu N, default the first this shell may
# use): in lock step only one of them works at a time, and on a shared core a message wakes its
# reader without a cross-core wake-up (about twice the steps/s here; launch_scripts/bench_ros.sh
# measures it). The teacher and the recorder get the other cores. --no-pin leaves it to the OS.
# Fast DDS reads config/fastdds_profile.xml unless FASTRTPS_DEFAULT_PROFILES_FILE is set.
# Defaults: the paper map, config/curriculum/paper.yaml, seed 0, trial 0, config/learning.yaml,
# the curriculum's episode budget, --out results/ros_stack. The per-episode rewards equal
# `prospective-experiment --method prospective --trials 1` with the same seed and inputs.
# --foxglove PORT also starts foxglove_view, a Foxglove WebSocket server on 127.0.0.1:PORT
# (map, markers, sampled observations, curriculum status, learning curve; README *Foxglove*).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
HERE="$ROOT/launch_scripts"
OUT="$ROOT/results/ros_stack"
MAP=""; CURRICULUM=""; LEARNING=""; SEED=0; TRIAL=0; EPISODES=""; DOMAIN=""
RECORD=1; BAG=""; PIN=1; CPU=""; FOXGLOVE=""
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
    --bag) BAG="$2"; shift 2 ;;
    --no-record) RECORD=0; shift ;;
    --cpu) CPU="$2"; shift 2 ;;
    --no-pin) PIN=0; shift ;;
    --foxglove) FOXGLOVE="$2"; shift 2 ;;
    -h|--help) sed -n '2,25p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "run_stack.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
if [ -n "$FOXGLOVE" ] && ! { [[ "$FOXGLOVE" =~ ^[0-9]{1,5}$ ]] && [ "$FOXGLOVE" -le 65535 ]; }; then
  echo "run_stack.sh: --foxglove takes a TCP port, 0-65535 (got '$FOXGLOVE')" >&2; exit 2
fi
for f in "$MAP" "$CURRICULUM" "$LEARNING"; do
  if [ -n "$f" ] && [ ! -f "$f" ]; then echo "run_stack.sh: no such file: $f" >&2; exit 2; fi
done
if [ "$RECORD" = 1 ]; then
  if [ -z "$BAG" ]; then  # the recorder's default run id; -2, -3, ... if that one is taken
    BAG="$ROOT/bags/run_$(date +%Y_%m_%d-%H_%M_%S)"; n=1; b="$BAG"
    while [ -e "$b.mcap" ]; do n=$((n + 1)); b="$BAG-$n"; done
    BAG="$b.mcap"
  fi
  BAG="$(realpath -m "$BAG")"
  if [ -e "$BAG" ]; then
    echo "run_stack.sh: the bag $BAG exists already (give another --bag, or remove it)" >&2
    exit 2
  fi
  mkdir -p "$(dirname "$BAG")"
elif [ -n "$BAG" ]; then
  echo "run_stack.sh: --bag and --no-record exclude each other" >&2; exit 2
fi
[ -n "${PROSPECTIVE_REPAIR_SETUP_DONE:-}" ] || "$HERE/setup.sh" >&2
export PROSPECTIVE_REPAIR_SETUP_DONE=1
MAP="$(realpath "${MAP:-$ROOT/config/maps/paper_30x30.txt}")"
CURRICULUM="$(realpath "${CURRICULUM:-$ROOT/config/curriculum/paper.yaml}")"
LEARNING="$(realpath "${LEARNING:-$ROOT/config/learning.yaml}")"
mkdir -p "$OUT"
OUT="$(realpath "$OUT")"

# Placement (see the top): the lock-step pair on one core, the teacher and recorder elsewhere.
LOCKSTEP_CPUS=""; OTHER_CPUS=""
if [ "$PIN" = 1 ]; then
  allowed=$("$ROOT/.venv/bin/python" -c \
    'import os; print(" ".join(map(str, sorted(os.sched_getaffinity(0)))))')
  CPU="${CPU:-${allowed%% *}}"
  if ! [[ "$CPU" =~ ^[0-9]+$ ]]; then
    echo "run_stack.sh: --cpu takes one CPU number (got '$CPU'); the pair shares that core" >&2
    exit 2
  fi
  if ! [[ " $allowed " == *" $CPU "* ]]; then
    echo "run_stack.sh: --cpu $CPU is not a CPU this shell may use (${allowed// /, })" >&2; exit 2
  fi
  others=$(for c in $allowed; do [ "$c" = "$CPU" ] || echo "$c"; done | paste -sd, -)
  LOCKSTEP_CPUS="$CPU"; OTHER_CPUS="${others:-$CPU}"
elif [ -n "$CPU" ]; then
  echo "run_stack.sh: --cpu and --no-pin exclude each other" >&2; exit 2
fi
export FASTRTPS_DEFAULT_PROFILES_FILE="${FASTRTPS_DEFAULT_PROFILES_FILE:-$ROOT/config/fastdds_profile.xml}"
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

PIDS=(); REC=""; REC_RC=""; FOX=""
stop_pid() {  # SIGTERM one pid, give it $2 tenths of a second, then SIGKILL; reap it
  local pid=$1 t
  for t in $(seq "$2"); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
  if kill -0 "$pid" 2>/dev/null; then
    echo "run_stack.sh: pid $pid did not stop; killing it" >&2
    kill -KILL "$pid" 2>/dev/null || true
  fi
}
stop_all() {  # SIGTERM each node by pid, give it 10 s to write its results, then SIGKILL;
  local pid   # then the recorder (SIGTERM, so it writes the MCAP summary; 15 s)
  for pid in "${PIDS[@]}"; do kill -TERM "$pid" 2>/dev/null || true; done
  for pid in "${PIDS[@]}"; do stop_pid "$pid" 100; wait "$pid" 2>/dev/null || true; done
  PIDS=()
  if [ -n "$REC" ]; then
    kill -TERM "$REC" 2>/dev/null || true
    stop_pid "$REC" 150
    REC_RC=0; wait "$REC" 2>/dev/null || REC_RC=$?
    REC=""
  fi
}
trap 'stop_all' EXIT
trap 'echo "run_stack.sh: interrupted" >&2; exit 130' INT TERM

echo "run_stack.sh: ROS_DOMAIN_ID=$DOMAIN; map $MAP; curriculum $CURRICULUM; seed $SEED;" \
  "logs and results in $OUT" >&2
start=$(date +%s.%N)
common=(--seed "$SEED" --trial "$TRIAL" --out "$OUT" --domain-id "$DOMAIN")
lockstep_pin=(); other_pin=(); rec_pin=()
if [ -n "$LOCKSTEP_CPUS" ]; then
  lockstep_pin=(--cpus "$LOCKSTEP_CPUS"); other_pin=(--cpus "$OTHER_CPUS")
  rec_pin=(-p "cpus:=$OTHER_CPUS")
  echo "run_stack.sh: gridworld_sim and learner on CPU $LOCKSTEP_CPUS, teacher and recorder" \
    "on $OTHER_CPUS" >&2
fi
if [ -n "$FOXGLOVE" ]; then  # the live view first: a port in use stops the run at once
  fox_cmd=("$ROOT/.venv/bin/foxglove_view")
  [ -x "${fox_cmd[0]}" ] || fox_cmd=("$ROOT/.venv/bin/python" -m prospective_repair.nodes.foxglove_view)
  "${fox_cmd[@]}" --ros-args -p "port:=$FOXGLOVE" "${rec_pin[@]}" >"$OUT/foxglove_view.log" 2>&1 &
  FOX=$!; PIDS+=("$FOX")
  for _ in $(seq 300); do  # at most 30 s
    grep -q 'serving the Foxglove WebSocket protocol' "$OUT/foxglove_view.log" && break
    kill -0 "$FOX" 2>/dev/null || break
    sleep 0.1
  done
  if ! grep -q 'serving the Foxglove WebSocket protocol' "$OUT/foxglove_view.log"; then
    echo "run_stack.sh: foxglove_view did not start on port $FOXGLOVE; its log:" \
      "$OUT/foxglove_view.log" >&2
    grep -m1 'refusing to start' "$OUT/foxglove_view.log" >&2 || tail -n 5 "$OUT/foxglove_view.log" >&2
    exit 2
  fi
  echo "run_stack.sh: Foxglove: $(grep -o 'ws://[^ ]*' "$OUT/foxglove_view.log" | head -n1)" \
    "(layout: config/foxglove_layout.json)" >&2
fi
if [ "$RECORD" = 1 ]; then  # not in PIDS: stopped after the nodes
  rec_cmd=("$ROOT/.venv/bin/recorder")
  [ -x "${rec_cmd[0]}" ] || rec_cmd=("$ROOT/.venv/bin/python" -m prospective_repair.nodes.recorder)
  "${rec_cmd[@]}" --ros-args --params-file "$ROOT/config/recorder.yaml" -p "output:=$BAG" \
    -p "ready_topics:=observation,action,episode_stats,learner_events" "${rec_pin[@]}" \
    >"$OUT/recorder.log" 2>&1 &
  REC=$!
  echo "run_stack.sh: recording to $BAG" >&2
fi
"$HERE/run_sim.sh" --map "$MAP" --curriculum "$CURRICULUM" --learning "$LEARNING" \
  "${common[@]}" "${lockstep_pin[@]}" >"$OUT/sim.log" 2>&1 &
SIM=$!; PIDS+=("$SIM")
"$HERE/run_learner.sh" --learning "$LEARNING" "${common[@]}" "${lockstep_pin[@]}" \
  >"$OUT/learner.log" 2>&1 &
LEARNER=$!; PIDS+=("$LEARNER")
echo "gridworld_sim $SIM learner $LEARNER${REC:+ recorder $REC}${FOX:+ foxglove_view $FOX}" > "$OUT/pids"
# The run starts with the teacher's first command: start it once the recorder has matched the
# simulator's and the learner's publishers (it logs 'ready:'; a message published before that
# would not reach the bag), then 0.5 s more for the publishers' side of the match. Without a
# recorder: 2 s, for the simulator and the learner to find each other.
if [ -n "$REC" ]; then
  for _ in $(seq 600); do  # at most 60 s
    grep -q '\] \[recorder\]: ready:' "$OUT/recorder.log" 2>/dev/null && break
    kill -0 "$REC" 2>/dev/null || break
    sleep 0.1
  done
  if ! kill -0 "$REC" 2>/dev/null; then
    echo "run_stack.sh: the recorder exited early; its log: $OUT/recorder.log" >&2
    tail -n 5 "$OUT/recorder.log" >&2 || true
    REC=""; exit 1
  fi
  grep -q '\] \[recorder\]: ready:' "$OUT/recorder.log" \
    || echo "run_stack.sh: the recorder has not matched every publisher after 60 s; going on" >&2
  sleep 0.5
else
  sleep 2
fi
teacher_args=(--map "$MAP" --curriculum "$CURRICULUM" "${common[@]}" "${other_pin[@]}")
[ -z "$EPISODES" ] || teacher_args+=(--episodes "$EPISODES")
"$HERE/run_teacher.sh" "${teacher_args[@]}" \
  > >(tee "$OUT/summary.txt") 2> >(tee "$OUT/teacher.log" >&2) &
TEACHER=$!; PIDS+=("$TEACHER")
echo "gridworld_sim $SIM learner $LEARNER teacher $TEACHER${REC:+ recorder $REC}${FOX:+ foxglove_view $FOX}" > "$OUT/pids"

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
  if [ -n "$REC" ] && ! kill -0 "$REC" 2>/dev/null; then
    echo "run_stack.sh: the recorder (pid $REC) exited early; its log: $OUT/recorder.log" >&2
    tail -n 5 "$OUT/recorder.log" >&2 || true
    exit 1
  fi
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
status=0
"$ROOT/.venv/bin/python" - "$OUT" "$WALL" <<'EOF' || status=$?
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
if [ "$RECORD" = 1 ]; then
  tail -n 1 "$OUT/recorder.log" >&2 || true
  if [ "$REC_RC" != 0 ]; then
    echo "run_stack.sh: the recorder exited with $REC_RC; its log: $OUT/recorder.log" >&2
    exit 1
  fi
  an=("$ROOT/.venv/bin/prospective-analyze")
  [ -x "${an[0]}" ] || an=("$ROOT/.venv/bin/python" -m prospective_repair.bag.analyze)
  arc=0
  "${an[@]}" "$BAG" --out "$OUT/learning_curve_bag.png" | tee "$OUT/bag_summary.txt" \
    || arc=$?
  [ "$arc" -eq 0 ] || { echo "run_stack.sh: prospective-analyze failed on $BAG" >&2; exit 1; }
  echo "bag: $BAG (summary in $OUT/bag_summary.txt)"
fi
exit "$status"
