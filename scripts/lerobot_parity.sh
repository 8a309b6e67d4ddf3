#!/usr/bin/env bash
# Optional parity job, not part of .ci/run: check midas's dataset layout against LeRobot's own reader and writer.
#
# Makes a separate virtual environment (LEROBOT_VENV, default .venv-lerobot) with LeRobot 0.4.4, the newest release
# that installs on Python 3.11, and runs tests/test_lerobot_parity.py in it (midas from this checkout, via PYTHONPATH).
# Where that environment cannot be made (no Python 3.11, no package registry) it says why and exits 0: skipped.
# A parity failure exits non-zero. Later runs reuse the environment (about 20 s).
set -euo pipefail
cd "$(dirname "$0")/.."
venv=${LEROBOT_VENV:-.venv-lerobot}
lerobot_version=0.4.4
skip() { echo "lerobot parity: skipped: $*" >&2; exit 0; }

ready() { [ -x "$venv/bin/python" ] && "$venv/bin/python" -c "import lerobot, mujoco, gymnasium, pytest, sys
from lerobot.datasets.lerobot_dataset import LeRobotDataset
sys.exit(lerobot.__version__ != '$lerobot_version')" >/dev/null 2>&1; }

if ! ready; then
  python_bin=${PYTHON:-}
  for candidate in python3.11 python3; do
    if [ -z "$python_bin" ] && command -v "$candidate" >/dev/null \
        && "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
      python_bin=$candidate
    fi
  done
  [ -n "$python_bin" ] || skip "Python 3.11 not found (set PYTHON=/path/to/python3.11)"
  echo "lerobot parity: making $venv with LeRobot $lerobot_version (a few minutes)" >&2
  "$python_bin" -m venv "$venv" || skip "cannot make a virtual environment in $venv"
  pins=$(mktemp)
  trap 'rm -f "$pins"' EXIT
  # torch: the CPU wheel (an unpinned torch is a multi-GB CUDA build). numpy < 2.4: LeRobot 0.4.4's add_frame turns a
  # float feature of shape [1] (next.reward) into a scalar with float(array), an error from numpy 2.4 on.
  printf 'torch==2.13.0\nnumpy<2.4\n' >"$pins"
  # LeRobot pins torch < 2.11 and a dozen robot, video and logging packages its dataset code does not import:
  # install it without dependencies, and what lerobot.datasets imports beside it (mujoco, gymnasium: midas.envs).
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -c "$pins" torch "numpy<2.4" \
      "datasets>=4,<5" pandas "pyarrow>=15" "huggingface-hub>=0.34.2,<0.36" "accelerate>=1.10,<2" "draccus==0.10.0" \
      "av>=15,<16" packaging pillow "mujoco==3.3.0" "gymnasium==1.4.0" safetensors "pytest>=8" \
    || skip "cannot install LeRobot's dataset dependencies into $venv (no package registry?)"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps "lerobot==$lerobot_version" \
    || skip "cannot install lerobot==$lerobot_version into $venv"
  if ! "$venv/bin/python" -c "import torchvision" >/dev/null 2>&1; then
    # lerobot.datasets imports torchvision (image transforms, video decoding), and the torchvision wheels beside the
    # CPU torch are CUDA builds that fail to import. A stand-in package: state-only datasets never call into it.
    site=$("$venv/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")
    mkdir -p "$site/torchvision/transforms"
    cat >"$site/torchvision/__init__.py" <<'PY'
"""Stand-in for torchvision in midas's LeRobot parity environment (scripts/lerobot_parity.sh): images and videos only."""
from torchvision import transforms  # noqa: F401


def set_video_backend(backend):
    raise RuntimeError("torchvision stand-in: no video decoding in the LeRobot parity environment")
PY
    cat >"$site/torchvision/transforms/__init__.py" <<'PY'
"""Stand-in: no image transforms in midas's LeRobot parity environment."""


def __getattr__(name):
    raise RuntimeError(f"torchvision stand-in: no transforms.{name} in the LeRobot parity environment")
PY
  fi
  ready || skip "LeRobot $lerobot_version was installed into $venv but lerobot.datasets does not import"
fi

"$venv/bin/python" - <<'PY'
import datasets, lerobot, numpy, pandas, pyarrow, torch
print(f"lerobot parity: lerobot {lerobot.__version__}, datasets {datasets.__version__}, pandas {pandas.__version__},"
      f" pyarrow {pyarrow.__version__}, numpy {numpy.__version__}, torch {torch.__version__}")
PY
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
# Offline, and LeRobot's and datasets' caches in a scratch folder: nothing is fetched or left in the home folder.
OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} HF_HUB_OFFLINE=1 HF_LEROBOT_HOME="$scratch/lerobot" \
  HF_DATASETS_CACHE="$scratch/datasets" PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" \
  "$venv/bin/python" -m pytest -q -p no:cacheprovider -W ignore::DeprecationWarning -W ignore::RuntimeWarning \
  tests/test_lerobot_parity.py "$@"
