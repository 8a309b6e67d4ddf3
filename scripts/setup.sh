#!/usr/bin/env bash
# Set up midas on a fresh machine: a virtual environment in .venv (or $VENV) with midas and its pinned dependencies.
# Idempotent: a second run only checks that everything is installed.
set -euo pipefail
cd "$(dirname "$0")/.."
python_bin=${PYTHON:-}
if [ -z "$python_bin" ]; then
  for candidate in python3.11 python3; do
    if command -v "$candidate" >/dev/null && "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
      python_bin=$candidate; break
    fi
  done
fi
if [ -z "$python_bin" ]; then
  echo "setup: Python 3.11 not found: install it or set PYTHON=/path/to/python3.11" >&2; exit 1
fi
venv=${VENV:-.venv}
if [ ! -x "$venv/bin/python" ]; then
  "$python_bin" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip
# constraints.txt pins torch (the CPU wheel), mujoco, metaworld, gymnasium and tyro so no dependency can replace them.
# The tensorboard extra too, so that the test suite checks --tensorboard.
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -c constraints.txt -e ".[dev,tensorboard]"
