#!/usr/bin/env bash
# Set up the optional LIBERO-Long environments (the `libero` extra) on a fresh machine, fully offline afterwards.
#
#   bash scripts/setup_libero.sh               # into .venv (made by scripts/setup.sh if missing)
#   VENV=.venv-libero bash scripts/setup_libero.sh
#
# 1. midas and its core dependencies, as scripts/setup.sh installs them (torch's CPU wheel, mujoco==3.3.0, ...).
# 2. The extra's packages (pyproject.toml, [project.optional-dependencies] libero), under constraints.txt. `libero` and
#    `bddl` go in without their declared dependencies: libero's would pull robomimic and an unpinned torchvision (a
#    CUDA build here, which fails to import beside the CPU torch) and training packages the environments never use.
# 3. `midas.envs.libero_setup.main()`: links the asset packages' meshes into libero's package (LIBERO would try to
#    download them at run time) and writes LIBERO's config.yaml into midas's own LIBERO_CONFIG_PATH (so importing
#    libero never asks a question); then one LIBERO-Long environment is built, reset and stepped as a check.
# Idempotent: a second run only checks.
set -euo pipefail
cd "$(dirname "$0")/.."
export VENV=${VENV:-.venv}
bash scripts/setup.sh
python="$VENV/bin/python"
pip() { "$python" -m pip install --quiet --disable-pip-version-check -c constraints.txt "$@"; }

extra=$("$python" - <<'PY'
import tomllib
with open("pyproject.toml", "rb") as f:
    print("\n".join(tomllib.load(f)["project"]["optional-dependencies"]["libero"]))
PY
)
no_deps=$(grep -E '^(libero|bddl)==' <<<"$extra")
with_deps=$(grep -vE '^(libero|bddl)==' <<<"$extra")
# shellcheck disable=SC2086  # one requirement per word
pip --no-deps $no_deps
# shellcheck disable=SC2086
pip $with_deps
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
"$python" -c "from midas.envs.libero_setup import main; main()"
"$python" -c "from midas.envs.libero_env import smoke_test; smoke_test()"
