#!/usr/bin/env bash
# Prospective repair on any world: the paper map and every map of the generated suite
# (config/maps/suite/), each with the curriculum derived from the map (no curriculum given),
# against flat-full on the same map; then the table of greedy success, steps over the optimum
# and per-trial convergence (episodes and agent steps), and a long prospective run on the paper
# map that shows it stays converged.
#   launch_scripts/any_world.sh [--trials N] [--seed S] [--out DIR] [--maps "FILE ..."]
#                               [--no-flat] [--no-long]
# Defaults: 10 trials, seed 0, results/any_world, the paper map and the whole suite.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/launch_scripts/lib/child.sh"  # (kill of this script: its job stops too)
child "$ROOT/launch_scripts/setup.sh"
TRIALS=10; SEED=0; OUT="$ROOT/results/any_world"; MAPS=""; FLAT=1; LONG=1
while [ $# -gt 0 ]; do
  case "$1" in
    --trials) TRIALS="$2"; shift 2 ;;
    --seed) SEED="$2"; shift 2 ;;
    --out) OUT="$2"; shift 2 ;;
    --maps) MAPS="$2"; shift 2 ;;
    --no-flat) FLAT=0; shift ;;
    --no-long) LONG=0; shift ;;
    -h|--help) sed -n '2,10p' "$0"; exit 0 ;;
    *) echo "any_world.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
[ -n "$MAPS" ] || MAPS="$ROOT/config/maps/paper_30x30.txt $(ls "$ROOT"/config/maps/suite/*.txt)"
EXP="$ROOT/.venv/bin/prospective-experiment"
mkdir -p "$OUT"
start=$(date +%s)
for map in $MAPS; do
  name="$(basename "$map" .txt)"
  echo "== $name: prospective, $TRIALS trials" >&2
  child "$EXP" --method prospective --trials "$TRIALS" --seed "$SEED" --map "$map" \
    --out "$OUT/$name/prospective" --quiet > /dev/null
  if [ "$FLAT" = 1 ]; then
    echo "== $name: flat-full, $TRIALS trials" >&2
    child "$EXP" --method flat-full --trials "$TRIALS" --seed "$SEED" --map "$map" \
      --out "$OUT/$name/flat-full" --quiet > /dev/null
  fi
done
if [ "$LONG" = 1 ]; then
  echo "== paper map: prospective for 30,000 episodes (as many as flat-full)" >&2
  child "$EXP" --method prospective --trials "$TRIALS" --seed "$SEED" --episodes 30000 \
    --out "$OUT/long/paper_30x30/prospective" --quiet > /dev/null
fi
child "$ROOT/.venv/bin/prospective-worlds" report "$OUT" --out "$OUT/results.md"
echo "any_world.sh: $(( $(date +%s) - start )) s in all; table: $OUT/results.md" >&2
