#!/usr/bin/env bash
# The scaling study: prospective repair, flat-full (a large budget) and flat-paper on generated
# worlds with 1 to 9 doors, as one sweep on Ray (prospective-sweep), then its tables, growth fits
# and figures, drawn from the saved table only (prospective-sweep-report).
#   launch_scripts/scaling_study.sh [--sweep FILE] [--out DIR] [--workers N] [--address ADDR]
#                                   [--reuse-any-code]
# Defaults: config/scaling_study.yaml, results/scaling, Ray on this machine with every core.
# A rerun skips the cells already in DIR that the same code ran (Ctrl-C and rerun to resume;
# --reuse-any-code keeps those of other code too). In DIR: results.parquet, cells/, scaling.md,
# scaling.json and the three figures (*_vs_doors.png).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
STOP_HINT="rerun to resume"
source "$ROOT/launch_scripts/lib/child.sh"  # (kill of this script: its job stops too)
child "$ROOT/launch_scripts/setup.sh"
SWEEP="$ROOT/config/scaling_study.yaml"; OUT="$ROOT/results/scaling"; EXTRA=()
need() { [ $# -ge 2 ] || { echo "scaling_study.sh: $1 needs a value" >&2; exit 2; }; }
while [ $# -gt 0 ]; do
  case "$1" in
    --sweep) need "$@"; SWEEP="$2"; shift 2 ;;
    --out) need "$@"; OUT="$2"; shift 2 ;;
    --workers) need "$@"; EXTRA+=(--workers "$2"); shift 2 ;;
    --address) need "$@"; EXTRA+=(--address "$2"); shift 2 ;;
    --reuse-any-code) EXTRA+=(--reuse-any-code); shift ;;
    -h|--help) sed -n '2,10p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "scaling_study.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
start=$(date +%s)
rc=0
child "$ROOT/.venv/bin/prospective-sweep" "$SWEEP" --out "$OUT" "${EXTRA[@]}" || rc=$?
if [ "$rc" -ne 0 ] && [ "$rc" -ne 1 ]; then  # 1: some cell failed; the table still holds the rest
  echo "scaling_study.sh: the sweep stopped (exit $rc); rerun to resume" >&2
  exit "$rc"
fi
child "$ROOT/.venv/bin/prospective-sweep-report" "$OUT" --title "Scaling study ($(basename "$SWEEP"))"
echo "scaling_study.sh: $(( $(date +%s) - start )) s in all; table: $OUT/scaling.md" >&2
exit "$rc"
