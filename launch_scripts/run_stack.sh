#!/usr/bin/env bash
# The ROS 2 stack (issue 4): gridworld_sim, learner and teacher as three processes on a
# ROS_DOMAIN_ID of their own (reserved with a lock, so two runs never share one) with
# localhost-only discovery. Runs the whole curriculum, stops every process, prints a per-stage
# summary. Node logs and results (teacher.json, learner.json, sim.json) go to --out.
#   launch_scripts/run_stack.sh [--map F] [--curriculum F] [--seed N] [--trial N] [--learning F]
#                               [--episodes N] [--out DIR] [--domain-id N]
#                               [--bag FILE | --no-record] [--cpu N | --no-pin]
#                               [--max-restarts N] [--checkpoint-every N] [--foxglove PORT]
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
# Defaults: the paper map, the curriculum derived from the map (config/curriculum/derived.yaml),
# seed 0, trial 0, config/learning.yaml,
# the curriculum's episode budget, --out results/ros_stack. The per-episode rewards equal
# `prospective-experiment --method prospective --trials 1` with the same seed and inputs.
# Supervision: a node that dies before the curriculum is done (SIGKILL, a crash) is restarted,
# at most --max-restarts times each (default 3), with the reason in the log and in
# --out/faults.json (also beside the bag as NAME.faults.json): the learner from its checkpoint
# (--out/learner.ckpt, every --checkpoint-every episodes, default 10), the teacher from its
# journal (--out/teacher.ckpt), the simulator from its state file (--out/sim.state; the cut
# episode starts again), the recorder into the next file of the run (NAME.part1.mcap, ...).
# The summary says what each fault cost and whether the bag is complete. Two runs at once:
# each takes its own domain id, its own --out (results/ros_stack-2, ... while the default one
# is in use) and, unless --cpu is given, a core for its pair that no other run's pair holds.
# --foxglove PORT also starts foxglove_view, a Foxglove WebSocket server on 127.0.0.1:PORT
# (map, markers, sampled observations, curriculum status, learning curve; README *Foxglove*);
# it is not supervised: if it dies, the run goes on without the live view.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
HERE="$ROOT/launch_scripts"
OUT=""
MAP=""; CURRICULUM=""; LEARNING=""; SEED=0; TRIAL=0; EPISODES=""; DOMAIN=""
RECORD=1; BAG=""; PIN=1; CPU=""; MAX_RESTARTS=3; CK_EVERY=10; FOXGLOVE=""; FOX=""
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
    --max-restarts) MAX_RESTARTS="$2"; shift 2 ;;
    --checkpoint-every) CK_EVERY="$2"; shift 2 ;;
    --foxglove) FOXGLOVE="$2"; shift 2 ;;
    -h|--help) sed -n '2,36p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "run_stack.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
if [ -n "$FOXGLOVE" ] && ! { [[ "$FOXGLOVE" =~ ^[0-9]{1,5}$ ]] && [ "$FOXGLOVE" -le 65535 ]; }; then
  echo "run_stack.sh: --foxglove takes a TCP port, 0-65535 (got '$FOXGLOVE')" >&2; exit 2
fi
for f in "$MAP" "$CURRICULUM" "$LEARNING"; do
  if [ -n "$f" ] && [ ! -f "$f" ]; then echo "run_stack.sh: no such file: $f" >&2; exit 2; fi
done
for v in "$MAX_RESTARTS" "$CK_EVERY"; do
  [[ "$v" =~ ^[0-9]+$ ]] || { echo "run_stack.sh: --max-restarts and --checkpoint-every take" \
    "a whole number (got '$v')" >&2; exit 2; }
done
if [ "$RECORD" = 0 ] && [ -n "$BAG" ]; then
  echo "run_stack.sh: --bag and --no-record exclude each other" >&2; exit 2
fi
[ -n "${PROSPECTIVE_REPAIR_SETUP_DONE:-}" ] || "$HERE/setup.sh" >&2
export PROSPECTIVE_REPAIR_SETUP_DONE=1
PY="$ROOT/.venv/bin/python"
MAP="$(realpath "${MAP:-$ROOT/config/maps/paper_30x30.txt}")"
CURRICULUM="$(realpath "${CURRICULUM:-$ROOT/config/curriculum/derived.yaml}")"
LEARNING="$(realpath "${LEARNING:-$ROOT/config/learning.yaml}")"

# The output folder is held with a lock for the whole run (fd 8): a second run at once takes
# the next free default folder, or refuses an --out that another run holds.
take_out() {  # take_out DIR: 0 if this run now holds DIR
  if mkdir -p "$1" && exec 8>"$1/.run_stack.lock" && flock -n 8; then return 0; fi
  exec 8>&-; return 1
}
if [ -z "$OUT" ]; then
  base="$ROOT/results/ros_stack"; OUT="$base"; n=1
  until take_out "$OUT"; do
    n=$((n + 1)); OUT="$base-$n"
    [ "$n" -le 50 ] || { echo "run_stack.sh: 50 runs hold $base-*" >&2; exit 1; }
  done
  [ "$n" = 1 ] || echo "run_stack.sh: $base is in use by another run; results in $OUT" >&2
elif ! take_out "$OUT"; then
  echo "run_stack.sh: another run_stack.sh is using --out $OUT (give another --out)" >&2; exit 2
fi
OUT="$(realpath "$OUT")"
RUN_ID=""; FAULTS_BAG=""
if [ "$RECORD" = 1 ]; then
  # The bag's name is taken by creating the file (O_EXCL), so two runs never pick one name.
  if [ -z "$BAG" ]; then  # the recorder's default run id; -2, -3, ... if that one is taken
    mkdir -p "$ROOT/bags"
    stem="$ROOT/bags/run_$(date +%Y_%m_%d-%H_%M_%S)"; n=1; BAG="$stem.mcap"
    until ( set -C; : > "$BAG" ) 2>/dev/null; do n=$((n + 1)); BAG="$stem-$n.mcap"; done
  else
    BAG="$(realpath -m "$BAG")"
    mkdir -p "$(dirname "$BAG")"
    if ! ( set -C; : > "$BAG" ) 2>/dev/null; then
      echo "run_stack.sh: the bag $BAG exists already (give another --bag, or remove it)" >&2
      exit 2
    fi
  fi
  RUN_ID="$(basename "$BAG" .mcap)"
  FAULTS_BAG="$(dirname "$BAG")/$RUN_ID.faults.json"
  rm -f "$FAULTS_BAG"
fi

# Placement (see the top): the lock-step pair on one core, the teacher and recorder elsewhere.
# Without --cpu, the pair takes the first allowed core that no other run's pair holds (a lock
# in /tmp/prospective_repair_cpus, fd 7), else the first allowed core.
LOCKSTEP_CPUS=""; OTHER_CPUS=""
if [ "$PIN" = 1 ]; then
  allowed=$("$PY" -c 'import os; print(" ".join(map(str, sorted(os.sched_getaffinity(0)))))')
  if [ -z "$CPU" ]; then
    mkdir -p /tmp/prospective_repair_cpus
    for c in $allowed; do
      exec 7>"/tmp/prospective_repair_cpus/$c.lock"
      if flock -n 7; then CPU=$c; break; fi
      exec 7>&-
    done
    CPU="${CPU:-${allowed%% *}}"
  fi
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
rm -f "$OUT"/teacher.json "$OUT"/learner.json "$OUT"/sim.json "$OUT"/pids "$OUT"/faults.json \
  "$OUT"/sim.state "$OUT"/learner.ckpt "$OUT"/learner.ckpt.prev "$OUT"/teacher.ckpt \
  "$OUT"/*.log

# A domain id no other run holds: the same lock files as prospective_repair.cli.domains.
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

# -- the nodes ----------------------------------------------------------------------------------
declare -A PID=() RESTARTS=() LOG=()
NODES=(gridworld_sim learner teacher)
SUPERVISED=(gridworld_sim learner teacher)
[ "$RECORD" = 0 ] || SUPERVISED+=(recorder)
PART=0; REC_RC=""
common=(--seed "$SEED" --trial "$TRIAL" --out "$OUT" --domain-id "$DOMAIN")
lockstep_pin=(); other_pin=(); rec_pin=()
if [ -n "$LOCKSTEP_CPUS" ]; then
  lockstep_pin=(--cpus "$LOCKSTEP_CPUS"); other_pin=(--cpus "$OTHER_CPUS")
  rec_pin=(-p "cpus:=$OTHER_CPUS")
fi
log_of() {  # the log of a node's n-th restart: sim.log, then sim.1.log, ...
  if [ "$2" = 0 ]; then echo "$OUT/$1.log"; else echo "$OUT/$1.$2.log"; fi
}
start_node() {  # start_node NAME RESUME(0/1): start (or restart) one node, note its pid
  local name=$1 resume=$2 n=${RESTARTS[$1]:-0} log extra args
  case "$name" in
    gridworld_sim)
      log=$(log_of sim "$n")
      extra=(-p "state_file:=$OUT/sim.state")
      [ "$resume" = 0 ] || extra+=(-p resume:=true)
      # (the recorder's subscriptions first, so that it misses none of a new one's messages)
      [ "$RECORD" = 0 ] || extra+=(-p wait_for_subscriber:=recorder_tap)
      "$HERE/run_sim.sh" --map "$MAP" --curriculum "$CURRICULUM" --learning "$LEARNING" \
        "${common[@]}" "${lockstep_pin[@]}" -- "${extra[@]}" >"$log" 2>&1 & ;;
    learner)
      log=$(log_of learner "$n")
      extra=(--checkpoint "$OUT/learner.ckpt" --checkpoint-every "$CK_EVERY")
      # Resume only from a checkpoint there is: a learner killed before its first one starts
      # afresh (the simulator's observations tell it where the run is).
      if [ "$resume" = 1 ] && { [ -s "$OUT/learner.ckpt" ] || [ -s "$OUT/learner.ckpt.prev" ]; }
      then extra+=(--resume); fi
      [ "$RECORD" = 0 ] || extra+=(-- -p wait_for_subscriber:=recorder_tap)
      "$HERE/run_learner.sh" --learning "$LEARNING" "${common[@]}" "${lockstep_pin[@]}" \
        "${extra[@]}" >"$log" 2>&1 & ;;
    teacher)
      log=$(log_of teacher "$n")
      args=(--map "$MAP" --curriculum "$CURRICULUM" "${common[@]}" "${other_pin[@]}")
      [ -z "$EPISODES" ] || args+=(--episodes "$EPISODES")
      extra=(-p "checkpoint_path:=$OUT/teacher.ckpt")
      [ "$resume" = 0 ] || extra+=(-p resume:=true)
      [ "$RECORD" = 0 ] || extra+=(-p wait_for_subscriber:=recorder_tap)
      "$HERE/run_teacher.sh" "${args[@]}" -- "${extra[@]}" \
        > >(tee -a "$OUT/summary.txt") 2> >(tee "$log" >&2) & ;;
    recorder)
      local out="$BAG"
      log="$OUT/recorder.log"
      if [ "$PART" -gt 0 ]; then
        out="$(dirname "$BAG")/$RUN_ID.part$PART.mcap"; log="$OUT/recorder.part$PART.log"
      fi
      local cmd=("$ROOT/.venv/bin/recorder")
      [ -x "${cmd[0]}" ] || cmd=("$PY" -m prospective_repair.nodes.recorder)
      extra=(-p "output:=$out" -p "run_id:=$RUN_ID" -p "part:=$PART")
      # (part 0's file was created empty above, to take its name)
      [ "$PART" -gt 0 ] || extra+=(-p overwrite:=true)
      "${cmd[@]}" --ros-args --params-file "$ROOT/config/recorder.yaml" "${extra[@]}" \
        -p "ready_topics:=observation,action,episode_stats,learner_events" "${rec_pin[@]}" \
        >"$log" 2>&1 & ;;
  esac
  PID[$name]=$!; LOG[$name]=$log
  local line="" k
  for k in "${SUPERVISED[@]}"; do [ -z "${PID[$k]:-}" ] || line+="$k ${PID[$k]} "; done
  [ -z "$FOX" ] || line+="foxglove_view $FOX "
  echo "${line% }" > "$OUT/pids"
}
nap() {  # sleep $1 s in a way a trapped signal interrupts at once (bash runs no trap while a
  # foreground child runs, and ignores a SIGINT sent to it alone if that child exits normally)
  sleep "$1" & wait $! || true
}
stop_pid() {  # SIGTERM one pid, give it $2 tenths of a second, then SIGKILL; reap it
  local pid=$1 t
  for t in $(seq "$2"); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
  if kill -0 "$pid" 2>/dev/null; then
    echo "run_stack.sh: pid $pid did not stop; killing it" >&2
    kill -KILL "$pid" 2>/dev/null || true
  fi
}
stop_all() {  # SIGTERM each node by pid, give it 10 s to write its results, then SIGKILL;
  local name pid  # then the recorder (SIGTERM, so it writes the MCAP summary; 15 s)
  for name in "${NODES[@]}"; do
    pid=${PID[$name]:-}; [ -z "$pid" ] || kill -TERM "$pid" 2>/dev/null || true
  done
  for name in "${NODES[@]}"; do
    pid=${PID[$name]:-}; [ -n "$pid" ] || continue
    stop_pid "$pid" 100; wait "$pid" 2>/dev/null || true; PID[$name]=""
  done
  if [ -n "$FOX" ]; then  # the live view (not supervised)
    kill -TERM "$FOX" 2>/dev/null || true
    stop_pid "$FOX" 100; wait "$FOX" 2>/dev/null || true; FOX=""
  fi
  pid=${PID[recorder]:-}
  if [ -n "$pid" ]; then
    kill -TERM "$pid" 2>/dev/null || true
    stop_pid "$pid" 150
    REC_RC=0; wait "$pid" 2>/dev/null || REC_RC=$?
    PID[recorder]=""
  fi
}
trap 'stop_all' EXIT
trap 'echo "run_stack.sh: interrupted" >&2; exit 130' INT TERM

# -- faults ---------------------------------------------------------------------------------------
restart_after() {  # restart_after NAME PID WAIT_STATUS: log why it died, restart it (bounded)
  local name=$1 pid=$2 rc=$3 noticed reason n part_file=""
  noticed=$(date +%s%N)
  if [ "$rc" -gt 128 ]; then
    reason="killed by signal $((rc - 128)) (SIG$(kill -l $((rc - 128)) 2>/dev/null || echo '?'))"
  else
    reason="exited with code $rc"
  fi
  n=${RESTARTS[$name]:-0}
  echo "run_stack.sh: $name (pid $pid) $reason; its log: ${LOG[$name]}" >&2
  tail -n 3 "${LOG[$name]}" >&2 2>/dev/null || true
  if [ "$n" -ge "$MAX_RESTARTS" ]; then
    echo "run_stack.sh: $name has died $((n + 1)) time(s), more than --max-restarts" \
      "$MAX_RESTARTS allows; giving up" >&2
    PID[$name]=""
    "$PY" -m prospective_repair.cli.run_summary fault "$OUT/faults.json" "$FAULTS_BAG" \
      "$name" "$pid" "$reason; not restarted" "$noticed" "" "" ""
    exit 1
  fi
  RESTARTS[$name]=$((n + 1))
  if [ "$name" = recorder ]; then PART=$((PART + 1)); part_file="$RUN_ID.part$PART.mcap"; fi
  start_node "$name" 1
  echo "run_stack.sh: restarted $name (restart $((n + 1)) of at most $MAX_RESTARTS) as pid" \
    "${PID[$name]}${part_file:+, recording into $part_file}" >&2
  "$PY" -m prospective_repair.cli.run_summary fault "$OUT/faults.json" "$FAULTS_BAG" "$name" \
    "$pid" "$reason" "$noticed" "$(date +%s%N)" "${PID[$name]}" "$part_file"
}

echo "run_stack.sh: ROS_DOMAIN_ID=$DOMAIN; map $MAP; curriculum $CURRICULUM; seed $SEED;" \
  "logs and results in $OUT" >&2
[ -z "$LOCKSTEP_CPUS" ] || echo "run_stack.sh: gridworld_sim and learner on CPU" \
  "$LOCKSTEP_CPUS, teacher and recorder on $OTHER_CPUS" >&2
: > "$OUT/summary.txt"
start=$(date +%s.%N)
if [ -n "$FOXGLOVE" ]; then  # the live view first: a port in use stops the run at once
  fox_cmd=("$ROOT/.venv/bin/foxglove_view")
  [ -x "${fox_cmd[0]}" ] || fox_cmd=("$PY" -m prospective_repair.nodes.foxglove_view)
  "${fox_cmd[@]}" --ros-args -p "port:=$FOXGLOVE" "${rec_pin[@]}" >"$OUT/foxglove_view.log" 2>&1 &
  FOX=$!
  for _ in $(seq 300); do  # at most 30 s
    grep -q 'serving the Foxglove WebSocket protocol' "$OUT/foxglove_view.log" && break
    kill -0 "$FOX" 2>/dev/null || break
    nap 0.1
  done
  if ! grep -q 'serving the Foxglove WebSocket protocol' "$OUT/foxglove_view.log"; then
    echo "run_stack.sh: foxglove_view did not start on port $FOXGLOVE; its log:" \
      "$OUT/foxglove_view.log" >&2
    grep -m1 'refusing to start' "$OUT/foxglove_view.log" >&2 \
      || tail -n 5 "$OUT/foxglove_view.log" >&2
    [ "$RECORD" = 0 ] || [ -s "$BAG" ] || rm -f "$BAG"  # the name reserved for the bag, unused
    exit 2
  fi
  echo "run_stack.sh: Foxglove: $(grep -o 'ws://[^ ]*' "$OUT/foxglove_view.log" | head -n1)" \
    "(layout: config/foxglove_layout.json)" >&2
fi
if [ "$RECORD" = 1 ]; then  # stopped after the nodes
  start_node recorder 0
  echo "run_stack.sh: recording to $BAG" >&2
fi
start_node gridworld_sim 0
start_node learner 0
# The run starts with the teacher's first command: start it once the recorder has matched the
# simulator's and the learner's publishers (it logs 'ready:'; a message published before that
# would not reach the bag), then 0.5 s more for the publishers' side of the match. Without a
# recorder: 2 s, for the simulator and the learner to find each other.
if [ "$RECORD" = 1 ]; then
  for _ in $(seq 600); do  # at most 60 s
    grep -q '\] \[recorder\]: ready:' "$OUT/recorder.log" 2>/dev/null && break
    kill -0 "${PID[recorder]}" 2>/dev/null || break
    nap 0.1
  done
  if ! kill -0 "${PID[recorder]}" 2>/dev/null; then
    echo "run_stack.sh: the recorder exited early; its log: $OUT/recorder.log" >&2
    tail -n 5 "$OUT/recorder.log" >&2 || true
    PID[recorder]=""; exit 1
  fi
  grep -q '\] \[recorder\]: ready:' "$OUT/recorder.log" \
    || echo "run_stack.sh: the recorder has not matched every publisher after 60 s; going on" >&2
  nap 0.5
else
  nap 2
fi
start_node teacher 0

# Supervise until the teacher has spent the budget (it exits 0 after writing teacher.json).
while :; do
  for name in "${SUPERVISED[@]}"; do
    pid=${PID[$name]}
    kill -0 "$pid" 2>/dev/null && continue
    rc=0; wait "$pid" 2>/dev/null || rc=$?
    if [ "$name" = teacher ] && [ "$rc" = 0 ] && [ -f "$OUT/teacher.json" ]; then
      PID[teacher]=""; break 2
    fi
    restart_after "$name" "$pid" "$rc"
  done
  nap 0.5
done
stop_all
end=$(date +%s.%N)
WALL="$(awk -v a="$start" -v b="$end" 'BEGIN {printf "%.1f", b - a}')"
rec_ok=1
if [ "$RECORD" = 1 ]; then
  last_log="$OUT/recorder.log"; [ "$PART" = 0 ] || last_log="$OUT/recorder.part$PART.log"
  tail -n 1 "$last_log" >&2 || true
  if [ "$REC_RC" != 0 ]; then
    echo "run_stack.sh: the recorder exited with $REC_RC; its log: $last_log" >&2
    rec_ok=0
  fi
fi
# The bag's analysis first (its completeness check reads every message once), then the run's
# summary, which takes the completeness from it, then the analysis.
arc=0
if [ "$RECORD" = 1 ] && [ "$rec_ok" = 1 ]; then
  an=("$ROOT/.venv/bin/prospective-analyze")
  [ -x "${an[0]}" ] || an=("$PY" -m prospective_repair.bag.analyze)
  rm -f "$OUT/bag_summary.json"
  "${an[@]}" "$BAG" --out "$OUT/learning_curve_bag.png" --json "$OUT/bag_summary.json" \
    > "$OUT/bag_summary.txt" || arc=$?
fi
set +e
"$PY" -m prospective_repair.cli.run_summary summary "$OUT" "$WALL" "${BAG:-}" "$rec_ok" \
  | tee -a "$OUT/summary.txt"
status=${PIPESTATUS[0]}
set -e
if [ "$RECORD" = 1 ]; then
  [ "$rec_ok" = 1 ] || exit 1
  cat "$OUT/bag_summary.txt"
  [ "$arc" -eq 0 ] || { echo "run_stack.sh: prospective-analyze failed on $BAG" >&2; exit 1; }
  echo "bag: $BAG (summary in $OUT/bag_summary.txt)"
fi
exit "$status"
