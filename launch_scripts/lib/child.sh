# Sourced by the launch scripts that run long jobs (any_world.sh, unseen_worlds.sh,
# reproduce_paper.sh, scaling_study.sh, bench.sh, bench_executor.sh):
#   child CMD [ARGS...]    run CMD as this script's child; return its exit status
# A SIGTERM, SIGINT or SIGHUP of the script is passed on to the running child as SIGTERM (a
# script's background child ignores SIGINT; the programs stop on SIGTERM as on Ctrl-C, keeping
# what they finished). Once the child has ended, the script exits with 128 + the signal's
# number (143 for SIGTERM, 130 for Ctrl-C), naming it. Without this, `kill` of a script ends
# the script alone and leaves its job running on, writing results no one waits for.
# Bash runs a trap only between commands, so the child runs in the background and the script
# waits for it: `wait` returns as soon as a trapped signal comes.
CHILD=""
STOPPED=""
child() {
  "$@" &
  CHILD=$!
  local rc
  while true; do
    rc=0
    wait "$CHILD" || rc=$?
    kill -0 "$CHILD" 2>/dev/null || break  # (else a trapped signal ended the wait, not it)
  done
  CHILD=""
  if [ -n "$STOPPED" ]; then
    echo "$(basename "$0"): stopped by SIG$STOPPED; $(basename "$1") ended with exit $rc" >&2
    exit $((128 + $(kill -l "$STOPPED")))
  fi
  return "$rc"
}
_child_stop() {
  STOPPED="$1"
  if [ -n "$CHILD" ]; then
    kill -TERM "$CHILD" 2>/dev/null || true
  else  # between two jobs: nothing runs, stop here
    echo "$(basename "$0"): stopped by SIG$STOPPED" >&2
    exit $((128 + $(kill -l "$STOPPED")))
  fi
}
trap '_child_stop TERM' TERM
trap '_child_stop INT' INT
trap '_child_stop HUP' HUP
