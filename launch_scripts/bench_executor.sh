#!/usr/bin/env bash
# Batch speed of prospective repair against flat-full, measured in one run on the same cores
# (issue 11's target: prospective's agent steps per second at least 25% of flat-full's).
# Runs `prospective-experiment` for both methods back to back (all cores, the paper map unless
# --map is given) and prints one JSON object: each method's agent steps, wall seconds and steps
# per second (from its summary.json), and the ratio.
#   launch_scripts/bench_executor.sh [--trials N] [--seed S] [--map FILE] [--out DIR]
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/launch_scripts/lib/child.sh"  # (kill of this script: its job stops too)
child "$ROOT/launch_scripts/setup.sh"
TRIALS=100; SEED=0; OUT=""; MAP=()
need() { [ $# -ge 2 ] || { echo "bench_executor.sh: $1 needs a value" >&2; exit 2; }; }
while [ $# -gt 0 ]; do
  case "$1" in
    --trials) need "$@"; TRIALS="$2"; shift 2 ;;
    --seed) need "$@"; SEED="$2"; shift 2 ;;
    --map) need "$@"; MAP=(--map "$2"); shift 2 ;;
    --out) need "$@"; OUT="$2"; shift 2 ;;
    -h|--help) sed -n '2,7p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "bench_executor.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
if [ -z "$OUT" ]; then OUT="$(mktemp -d)"; trap 'rm -rf "$OUT"' EXIT; fi
for method in prospective flat-full; do
  echo "== $method: $TRIALS trials" >&2
  child "$ROOT/.venv/bin/prospective-experiment" --method "$method" --trials "$TRIALS" \
    --seed "$SEED" "${MAP[@]}" --out "$OUT/$method" >&2
done
"$ROOT/.venv/bin/python" - "$OUT" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
rows = {}
for m in ('prospective', 'flat-full'):
    s = json.loads((out / m / 'summary.json').read_text(encoding='utf-8'))
    rows[m] = {'agent_steps': s['agent_steps'], 'wall_s': s['wall_s'],
               'steps_per_s': s['steps_per_s'], 'trials': s['trials']}
rows['prospective_over_flat_full'] = round(rows['prospective']['steps_per_s']
                                           / rows['flat-full']['steps_per_s'], 4)
print(json.dumps(rows))
PY
