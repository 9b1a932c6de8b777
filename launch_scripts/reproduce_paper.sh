#!/usr/bin/env bash
# Reproduce the paper's comparison: flat-paper, flat-full and prospective, 100 trials each on the
# paper map, then the figures (3, 4, 5, 6 and all three methods on one axis) and a results table.
#   launch_scripts/reproduce_paper.sh [--trials N] [--seed S] [--out DIR]
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/launch_scripts/lib/child.sh"  # (kill of this script: its job stops too)
child "$ROOT/launch_scripts/setup.sh"
TRIALS=100; SEED=0; OUT="$ROOT/results/paper"
while [ $# -gt 0 ]; do
  case "$1" in
    --trials) TRIALS="$2"; shift 2 ;;
    --seed) SEED="$2"; shift 2 ;;
    --out) OUT="$2"; shift 2 ;;
    *) echo "reproduce_paper.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
PY="$ROOT/.venv/bin/python"
start=$(date +%s)
for method in flat-paper flat-full prospective; do
  echo "== $method: $TRIALS trials" >&2
  child "$ROOT/.venv/bin/prospective-experiment" --method "$method" --trials "$TRIALS" --seed "$SEED" \
    --out "$OUT/$method"
done
child "$PY" -m prospective_repair.cli.figures --out "$OUT"
echo "reproduce_paper.sh: $(( $(date +%s) - start )) s in all; table: $OUT/results.md" >&2
