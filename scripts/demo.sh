#!/usr/bin/env bash
# Set up (idempotent) and run the one-command demo: collect a small Meta-World target dataset and a source clip
# set, train VeoRL's three stages with preset=cpu_small, evaluate and write the report to runs/demo/run/.
# Extra arguments are passed to `veorl demo` (e.g. task=drawer-open train.eval.episodes=50).
# `bash scripts/demo.sh --world-model` runs the older world-model-only demo (examples/world_model_demo.py).
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"

export EXTRAS="${EXTRAS:-metaworld,video}"
bash scripts/setup.sh

VENV="${VENV:-$REPO/.venv}"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
if [ "${1:-}" = "--world-model" ]; then
    shift
    exec "$VENV/bin/python" examples/world_model_demo.py "$@"
fi
exec "$VENV/bin/veorl" demo "$@"
