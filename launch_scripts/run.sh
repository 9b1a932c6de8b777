#!/usr/bin/env bash
# The main job. Until the ROS stack lands (issue 4), this runs the default batch experiment:
# prospective repair on the paper map with the paper curriculum, 100 trials on all cores, and
# says where its results and figures are. Arguments go to prospective-experiment and override
# the defaults (argparse keeps the last value), e.g. --trials 10 --seed 3 --map F --out DIR.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/launch_scripts/setup.sh"
OUT="$ROOT/results/prospective"
prev=""
for a in "$@"; do
  [ "$prev" = "--out" ] && OUT="$a"
  prev="$a"
done
"$ROOT/.venv/bin/prospective-experiment" --method prospective --trials 100 --out "$OUT" "$@"
echo "learning curve: $OUT/learning_curve.png; figures: $OUT/figure*.png; summary: $OUT/summary.json"
