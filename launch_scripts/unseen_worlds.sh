#!/usr/bin/env bash
# Prospective repair on worlds nobody has seen: draw worlds at random (`prospective-worlds
# sample`: the doors, depth, routes, buttons, rooms and size all from a seed), run prospective
# repair with the curriculum derived from each, and write the table of launch_scripts/any_world.sh
# (greedy success, steps over the optimum, per-trial convergence) for them. A held-out check: the
# learner's rules were judged on the committed suite, never on these.
#   launch_scripts/unseen_worlds.sh [--count N] [--seed S] [--max-doors D] [--trials T]
#                                   [--out DIR] [--flat]
# Defaults: 12 worlds, a fresh seed (printed, and kept in DIR/worlds/recipe.yaml), up to 9 doors,
# 5 trials (seed 0), results/unseen; --flat also runs flat-full on each world.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/launch_scripts/lib/child.sh"  # (kill of this script: its job stops too)
COUNT=12; SEED=""; MAXD=9; TRIALS=5; OUT="$ROOT/results/unseen"; FLAT=--no-flat
need() { [ $# -ge 2 ] || { echo "unseen_worlds.sh: $1 needs a value" >&2; exit 2; }; }
while [ $# -gt 0 ]; do
  case "$1" in
    --count) need "$@"; COUNT="$2"; shift 2 ;;
    --seed) need "$@"; SEED="$2"; shift 2 ;;
    --max-doors) need "$@"; MAXD="$2"; shift 2 ;;
    --trials) need "$@"; TRIALS="$2"; shift 2 ;;
    --out) need "$@"; OUT="$2"; shift 2 ;;
    --flat) FLAT=""; shift ;;
    -h|--help) sed -n '2,10p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "unseen_worlds.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
case "$OUT" in
  *[[:space:]]*) echo "unseen_worlds.sh: --out $OUT: a folder without spaces, please" >&2; exit 2 ;;
esac
if [ -e "$OUT" ] && [ -n "$(ls -A "$OUT")" ]; then
  echo "unseen_worlds.sh: $OUT exists and is not empty; give another --out" >&2
  exit 2
fi
child "$ROOT/launch_scripts/setup.sh"
child "$ROOT/.venv/bin/prospective-worlds" sample --count "$COUNT" ${SEED:+--seed "$SEED"} \
  --max-doors "$MAXD" --out "$OUT/worlds"
child "$ROOT/launch_scripts/any_world.sh" --trials "$TRIALS" --out "$OUT" --no-long $FLAT \
  --maps "$(ls "$OUT"/worlds/*.txt | tr '\n' ' ')"
