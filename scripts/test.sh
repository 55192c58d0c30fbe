#!/usr/bin/env bash
# Set up (idempotent) and run lint + tests.
#
#   bash scripts/test.sh                 # everything
#   bash scripts/test.sh -m "not slow"   # extra arguments go to pytest
#   bash scripts/test.sh -n 0            # in one process (the default spreads the tests over PYTEST_WORKERS=2)
#
# Honours the same environment variables as scripts/setup.sh (VENV, TORCH_SPEC, EXTRAS, ...).
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"

# The tests run the real simulators and codecs, so every optional extra is installed by default.
EXTRAS="${EXTRAS:-all}" bash scripts/setup.sh

VENV="${VENV:-$REPO/.venv}"
PY="$VENV/bin/python"

# Headless rendering defaults for the simulators (MuJoCo, pygame).
export MUJOCO_GL="${MUJOCO_GL:-egl}"
export SDL_VIDEODRIVER="${SDL_VIDEODRIVER:-offscreen}"

lint_dirs=()
for d in src tests benchmarks examples; do
    [ -d "$d" ] && lint_dirs+=("$d")
done

if [ "${#lint_dirs[@]}" -gt 0 ]; then
    echo "[test] ruff check ${lint_dirs[*]}"
    "$PY" -m ruff check "${lint_dirs[@]}"
    echo "[test] ruff format --check ${lint_dirs[*]}"
    "$PY" -m ruff format --check "${lint_dirs[@]}"
else
    echo "[test] no source directories to lint"
fi

# pytest-xdist: the tests in PYTEST_WORKERS processes (2: this project's CI machines have 2 cores); a later -n wins
workers=(-n "${PYTEST_WORKERS:-2}")
echo "[test] pytest ${workers[*]} $*"
exec "$PY" -m pytest "${workers[@]}" "$@"
