#!/usr/bin/env bash
# Quick start, main job on the embedded default: set up, evaluate the shipped generalist zero-shot on the held-out task
# door-lock, then `midas adapt`: one scripted demonstration at full randomization, Stage I (LoRA behaviour cloning),
# evaluation of pi_base^1, Stage II (MiDAS with its defaults, cpu preset) and the final evaluation, 50 episodes each.
# Its Stage II took 49 min on 2 CPU cores beside a second run (the same cell through midas bench); run it again to
# resume or to reprint.
# QUICK=1 stops after Stage I and its evaluation (about 2 minutes).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
midas=.venv/bin/midas
out=runs/quickstart
mkdir -p "$out"
if [ ! -f "$out/zero_shot.json" ]; then
  "$midas" eval --task door-lock --episodes 50 --reset full --seed 1000 --json "$out/zero_shot.json"
fi
if [ "${QUICK:-0}" = 1 ]; then
  [ -f "$out/demos/meta/info.json" ] || "$midas" demos --task door-lock --num 1 --seed 0 --reset full --out "$out/demos"
  [ -f "$out/bc/policy/config.json" ] || "$midas" bc --task door-lock --demos "$out/demos" --out "$out/bc"
  "$midas" eval --policy "$out/bc" --task door-lock --episodes 50 --reset full --seed 1000 --json "$out/bc_eval.json"
elif [ -f "$out/adapt/run.json" ]; then
  "$midas" adapt --resume "$out/adapt"
else
  "$midas" adapt --task door-lock --demos 1 --seed 0 --reset full --out "$out/adapt"
fi
