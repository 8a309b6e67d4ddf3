#!/usr/bin/env bash
# Quick start, main job on the embedded default: set up; collect one scripted demonstration of the held-out task
# door-lock at full randomization; evaluate the shipped generalist zero-shot; Stage I (LoRA behaviour cloning, cpu
# preset) on the demonstration; evaluate pi_base^1. 50 episodes each. (Becomes `midas adapt` once Stage II has results.)
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
out=runs/quickstart
rm -rf "$out"
.venv/bin/midas demos --task door-lock --num 1 --seed 0 --reset full --out "$out/demos"
.venv/bin/midas eval --task door-lock --episodes 50 --reset full --seed 1000 --json "$out/zero_shot.json"
.venv/bin/midas bc --task door-lock --demos "$out/demos" --out "$out/bc"
.venv/bin/midas eval --policy "$out/bc" --task door-lock --episodes 50 --reset full --seed 1000 --json "$out/bc_eval.json"
