#!/usr/bin/env bash
# Set up (idempotent) and run the demo: a small world-model training run on procedurally
# generated videos. Extra arguments are passed to examples/world_model_demo.py.
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"

bash scripts/setup.sh

VENV="${VENV:-$REPO/.venv}"
exec "$VENV/bin/python" examples/world_model_demo.py "$@"
