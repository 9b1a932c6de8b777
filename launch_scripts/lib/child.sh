# Sourced by the launch scripts that run long jobs (any_world.sh, unseen_worlds.sh,
# reproduce_paper.sh, scaling_study.sh, bench.sh, bench_executor.sh):
#   child CMD [ARGS...]    run CMD as this script's child; return its exit status
# A SIGTERM, SIGINT or SIGHUP of the script is passed on to the running child as SIGTERM (a
# script's background child ignores SIGINT; the programs stop on SIGTERM as on Ctrl-C, keeping
# what they finished). Once the child has ended, the script exits with 128 + the signal's
# number (143 for SIGTERM, 130 for Ctrl-C), naming it, and STOP_HINT if the script set one.
# Without this, `kill` of a script ends the script alone and leaves its job running on,
# writing results no one waits for.
# Bash runs a trap only between commands, so the child runs in the background and the script
# waits for it: `wait` returns as soon as a trapped signal comes, and the loop waits again
# (bash keeps an ended child's status for `wait`) until the child has ended.
CHILD=""
STOPPED=""
TRAPPED=""
STOP_HINT="${STOP_HINT:-}"
child() {
  if [ -n "$STOPPED" ]; then  # (a stop that came between two jobs)
    echo "$(basename "$0"): stopped by SIG$STOPPED${STOP_HINT:+; $STOP_HINT}" >&2
    exit $((128 + $(kill -l "$STOPPED")))
  fi
  "$@" &
  CHILD=$!
  local rc
  while true; do
    rc=0
    TRAPPED=""
    wait "$CHILD" || rc=$?
    [ -n "$TRAPPED" ] || break  # (else the trap ended the wait, not the child)
  done
  CHILD=""
  if [ -n "$STOPPED" ]; then
    echo "$(basename "$0"): stopped by SIG$STOPPED; $(basename "$1") ended with exit $rc${STOP_HINT:+; $STOP_HINT}" >&2
    exit $((128 + $(kill -l "$STOPPED")))
  fi
  return "$rc"
}
_child_stop() {
  STOPPED="$1"
  TRAPPED=1
  local jobs
  jobs="$(jobs -p)"  # the child, also if the signal came before `CHILD=$!` ran
  if [ -n "$jobs" ]; then
    # shellcheck disable=SC2086  # (one pid per word)
    kill -TERM $jobs 2>/dev/null || true
  elif [ -z "$CHILD" ]; then  # between two jobs: nothing runs, stop here
    echo "$(basename "$0"): stopped by SIG$STOPPED${STOP_HINT:+; $STOP_HINT}" >&2
    exit $((128 + $(kill -l "$STOPPED")))
  fi
}
trap '_child_stop TERM' TERM
trap '_child_stop INT' INT
trap '_child_stop HUP' HUP
