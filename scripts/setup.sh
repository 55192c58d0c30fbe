#!/usr/bin/env bash
# One-shot, idempotent setup for veorl_torchrl.
#
#   bash scripts/setup.sh
#
# What it does:
#   1. As root with apt-get: installs the system libraries the tests and simulators need
#      (EGL/OSMesa/GLFW for MuJoCo rendering, ffmpeg for video). As non-root it only
#      prints which packages are needed.
#   2. Creates a virtual environment (default: .venv in the repo root) if absent.
#   3. Upgrades pip.
#   4. Installs torch only if it is not importable yet (default: the CPU build torch==2.13.0).
#   5. Installs this package in editable mode with the [dev] extra plus any extras in $EXTRAS.
#
# Environment variables:
#   VENV        path of the virtual environment (default: <repo>/.venv)
#   PYTHON      interpreter used to create the venv (default: python3)
#   TORCH_SPEC  pip arguments used to install torch. When set, it is always passed to pip,
#               e.g. TORCH_SPEC='torch' (latest from PyPI, CUDA build on Linux) or
#               TORCH_SPEC='torch --index-url https://download.pytorch.org/whl/cu124'.
#               When unset, torch==2.13.0 is installed only if torch is missing.
#   EXTRAS      comma-separated optional extras, e.g. EXTRAS=metaworld,video (see pyproject.toml)
#   SETUP_FORCE set to 1 to reinstall the package even if nothing changed since the last run
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"

VENV="${VENV:-$REPO/.venv}"
PYTHON="${PYTHON:-python3}"
DEFAULT_TORCH_SPEC="torch==2.13.0"
EXTRAS="${EXTRAS:-}"
APT_PACKAGES=(libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 libglfw3 ffmpeg)

log() { printf '[setup] %s\n' "$*"; }

# ---------------------------------------------------------------- 1. system packages
if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
    missing=()
    for pkg in "${APT_PACKAGES[@]}"; do
        if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed"; then
            missing+=("$pkg")
        fi
    done
    # python3 -m venv needs ensurepip; Debian's system python ships it in python3-venv.
    if ! "$PYTHON" -c 'import ensurepip' >/dev/null 2>&1 && [ ! -x "$VENV/bin/python" ]; then
        missing+=(python3-venv)
    fi
    if [ "${#missing[@]}" -eq 0 ]; then
        log "system packages already installed: ${APT_PACKAGES[*]}"
    else
        log "apt-get update"
        DEBIAN_FRONTEND=noninteractive apt-get update -qq
        installable=()
        for pkg in "${missing[@]}"; do
            if apt-cache show "$pkg" >/dev/null 2>&1; then
                installable+=("$pkg")
            else
                log "WARNING: apt has no package '$pkg' on this release; skipping it"
            fi
        done
        if [ "${#installable[@]}" -gt 0 ]; then
            log "apt-get install ${installable[*]}"
            DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
                "${installable[@]}" >/dev/null
        fi
    fi
else
    log "not root (or no apt-get): skipping system packages."
    log "NOTE: rendering/video features need these Debian packages (install them with sudo):"
    log "      apt-get install --no-install-recommends ${APT_PACKAGES[*]}"
fi

# ---------------------------------------------------------------- 2. virtual environment
if [ -x "$VENV/bin/python" ]; then
    log "using existing venv $VENV"
else
    log "creating venv $VENV with $("$PYTHON" --version 2>&1)"
    "$PYTHON" -m venv "$VENV"
fi
PY="$VENV/bin/python"
PIP=("$PY" -m pip)

# The package install is skipped when nothing relevant changed since the last successful run.
stamp_file="$VENV/.veorl_torchrl_setup_stamp"
stamp="$(
    {
        echo "$REPO"
        echo "extras=$EXTRAS"
        echo "torch_spec=${TORCH_SPEC:-}"
        cat pyproject.toml
    } | sha256sum | cut -d' ' -f1
)"
up_to_date=0
if [ "${SETUP_FORCE:-0}" != "1" ] && [ -f "$stamp_file" ] && [ "$(cat "$stamp_file")" = "$stamp" ] \
    && "$PY" -c 'import veorl_torchrl, torch' >/dev/null 2>&1; then
    up_to_date=1
fi

# ---------------------------------------------------------------- 3. pip
if [ "$up_to_date" -eq 0 ]; then
    log "upgrading pip"
    "${PIP[@]}" install -q --upgrade pip
fi

# ---------------------------------------------------------------- 4. torch
if [ -n "${TORCH_SPEC:-}" ]; then
    if [ "$up_to_date" -eq 0 ]; then
        log "installing torch from TORCH_SPEC: $TORCH_SPEC"
        # shellcheck disable=SC2086  # TORCH_SPEC may hold several pip arguments
        "${PIP[@]}" install -q $TORCH_SPEC
    fi
elif "$PY" -c 'import torch' >/dev/null 2>&1; then
    log "torch already importable; not installing torch"
else
    log "torch not found; installing $DEFAULT_TORCH_SPEC (set TORCH_SPEC to choose another build)"
    "${PIP[@]}" install -q "$DEFAULT_TORCH_SPEC"
fi

# ---------------------------------------------------------------- 5. the package
target=".[dev${EXTRAS:+,$EXTRAS}]"
if [ "$up_to_date" -eq 1 ]; then
    log "veorl-torchrl[dev${EXTRAS:+,$EXTRAS}] already installed and up to date (SETUP_FORCE=1 to reinstall)"
else
    log "pip install -e \"$target\""
    "${PIP[@]}" install -q -e "$target"
    echo "$stamp" >"$stamp_file"
fi

log "done: $("$PY" -c 'import sys, torch, torchrl, tensordict; print(f"python {sys.version.split()[0]}, torch {torch.__version__}, torchrl {torchrl.__version__}, tensordict {tensordict.__version__}")')"
log "venv: $VENV"
