#!/usr/bin/env bash
# Speed of the core, measured in one run (SPEC section 7, issue 2): the Q-learning kernel against
# a plain C loop (bench/qloop.c, gcc -O2) and a textbook Python learner, on one pinned core, and
# the wall time of `prospective-experiment --method flat-full --trials 100 --episodes 30000` on
# all cores. Prints exactly one JSON object on stdout; setup and progress go to stderr.
#   launch_scripts/bench.sh            # the full measurement (about two minutes)
#   launch_scripts/bench.sh --quick    # the experiment with 10 trials, extrapolated to 100
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/launch_scripts/setup.sh" >&2
cd "$ROOT"
exec "$ROOT/.venv/bin/python" -m prospective_repair.cli.bench "$@"
