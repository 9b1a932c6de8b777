#!/usr/bin/env bash
# The whole test suite: setup first (idempotent), then pytest over tests/, on every core
# (pytest-xdist; TEST_WORKERS=N sets the number of workers, TEST_WORKERS=0 runs in one process).
# Tests that start a Ray cluster share the xdist group "ray" and so run one after another.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/launch_scripts/setup.sh"
cd "$ROOT"
exec "$ROOT/.venv/bin/python" -m pytest tests -q -p no:cacheprovider \
    -n "${TEST_WORKERS:-$(nproc)}" --dist loadgroup "$@"
