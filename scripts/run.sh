#!/usr/bin/env bash
# Quick start, main job on the embedded default: set up, collect one scripted demonstration of the held-out
# task door-lock near Meta-World's variation 0, and summarise the dataset. (Becomes `midas adapt` once Stage II lands.)
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/midas demos --task door-lock --num 1 --seed 0 --reset near:0.02 --out runs/quickstart/demos --overwrite
.venv/bin/midas inspect runs/quickstart/demos
