#!/usr/bin/env bash
# Idempotent setup: creates .venv with the pinned packages of requirements.txt and installs this
# project's package in editable mode. Safe to run again; it only reinstalls when the pins change.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
PY="${PYTHON:-python3}"
STAMP="$VENV/.setup-stamp"

want="$( (cat "$ROOT/requirements.txt" "$ROOT/src/prospective_repair/setup.py"; "$PY" --version) \
  | sha256sum | cut -d' ' -f1)"
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ] && [ -x "$VENV/bin/python" ]; then
  exit 0
fi
if [ ! -x "$VENV/bin/python" ]; then
  echo "setup: creating $VENV with $("$PY" --version)" >&2
  "$PY" -m venv "$VENV"
fi
echo "setup: installing pinned packages (requirements.txt)" >&2
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip==24.3.1 >&2
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check -r "$ROOT/requirements.txt" >&2
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps \
  -e "$ROOT/src/prospective_repair" >&2
echo "$want" > "$STAMP"
echo "setup: done" >&2
