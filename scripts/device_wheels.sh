#!/usr/bin/env bash
# Download, here, the wheels a GPU machine without internet access needs to run benchmarks/gpu_check.sh: the
# packages this project needs that a stock CUDA + PyTorch image lacks (torchrl, tensordict, hydra, gymnasium,
# Meta-World + MuJoCo for the paper protocol's evaluation env), at the versions installed in this checkout's venv,
# for CPython 3.12 on x86-64 Linux (PY_VERSION=3.11 etc. for another interpreter there).
#
#   bash scripts/device_wheels.sh              # -> .whl/ (git-ignored), about 50 MB
#
# There, from the repository root (torch comes from the machine's own install):
#
#   python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .whl/*.whl \
#       && PYTHONPATH=/tmp/site bash benchmarks/gpu_check.sh --out /tmp/gpu_check.txt
#
# torchrl's wheel holds a C++ extension built for the torch it was released with; on another torch, torchrl warns
# that the extension did not load and runs without it (it serves TorchRL's prioritized replay, which this project
# does not use). Not yet tried on a GPU machine.
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"
PY="${VENV:-$REPO/.venv}/bin/python"
[ -x "$PY" ] || { echo "device_wheels.sh: no venv at ${VENV:-$REPO/.venv}; run bash scripts/setup.sh first" >&2; exit 1; }
PY_VERSION="${PY_VERSION:-3.12}"
OUT_DIR="${OUT_DIR:-$REPO/.whl}"

# the distributions the package and its tests import that the CUDA image does not hold (its list: numpy, torch,
# matplotlib, tqdm, pytest, pytest-xdist, imageio, cloudpickle, pyyaml, ... are there)
NAMES=(torchrl tensordict hoptorch pyvers hydra-core omegaconf gymnasium farama-notifications metaworld mujoco glfw
       pyopengl submitit)
# antlr4-python3-runtime (hydra's parser) is published as a source archive only: built into a wheel here
SOURCE_ONLY=(antlr4-python3-runtime)

pins=()
for name in "${NAMES[@]}" "${SOURCE_ONLY[@]}"; do
    version="$("$PY" -c "import importlib.metadata as m, sys; print(m.version(sys.argv[1]))" "$name")" || {
        echo "device_wheels.sh: $name is not installed in the venv; run bash scripts/setup.sh (EXTRAS=all)" >&2
        exit 1
    }
    pins+=("$name==$version")
done

mkdir -p "$OUT_DIR"
platforms=()
for p in manylinux_2_28_x86_64 manylinux_2_27_x86_64 manylinux_2_17_x86_64 manylinux2014_x86_64 manylinux1_x86_64; do
    platforms+=(--platform "$p")
done
n=${#NAMES[@]}
echo "[device_wheels] downloading ${pins[*]:0:$n} for CPython $PY_VERSION"
"$PY" -m pip download -q --no-deps --only-binary=:all: --python-version "$PY_VERSION" --implementation cp \
    "${platforms[@]}" -d "$OUT_DIR" "${pins[@]:0:$n}"
echo "[device_wheels] building ${pins[*]:$n}"
"$PY" -m pip wheel -q --no-deps -w "$OUT_DIR" "${pins[@]:$n}"
echo "[device_wheels] $(find "$OUT_DIR" -name '*.whl' | wc -l) wheels, $(du -sh "$OUT_DIR" | cut -f1) in $OUT_DIR"
