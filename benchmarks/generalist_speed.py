"""Generalist costs: checkpoint size, chunk-sampling latency (batch 1 and 10, base and Stage I with LoRA), the time of
a pretraining step and of a Stage I step, and the pretraining wall-clock read from the shipped report.

Run:  python benchmarks/generalist_speed.py [--policy DIR] [--repeats 200] [--out results/generalist/speed.md]
Medians over ``repeats`` calls after a warm-up, torch on 2 threads.
"""

from __future__ import annotations

import argparse
import os
import json
import platform
import time
from pathlib import Path

import torch
from _timing import median_ms  # benchmarks/_timing.py

from midas.policies.stage1_policy import add_lora
from midas.config import get_preset
from midas.envs.tasks import TASKS
from midas.policies.generalist.model import GeneralistPolicy
from midas.policies.loading import DEFAULT_GENERALIST


def observation(batch: int) -> dict:
    return {"state": torch.randn(batch, 39) * 0.1, "instruction": [TASKS["door-lock"].instruction] * batch}


def train_step_ms(policy: GeneralistPolicy, batch: int, flow_samples: int, repeats: int) -> float:
    params = [p for p in policy.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=1e-5, fused=True)
    data = {"obs": observation(batch), "chunk": torch.rand(batch, 10, 4) * 2 - 1}

    def step():
        loss = policy.loss(data, flow_samples=flow_samples)
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        optimizer.step()

    return median_ms(step, repeats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default=str(DEFAULT_GENERALIST))
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--out", default="results/generalist/speed.md")
    args = parser.parse_args()
    torch.set_num_threads(2)
    folder = Path(args.policy)
    policy = GeneralistPolicy.load(folder).eval()
    rows = {"checkpoint MB (model.safetensors)": (folder / "model.safetensors").stat().st_size / 1e6,
            "parameters": sum(p.numel() for p in policy.parameters())}
    for b in (1, 10):
        rows[f"sample one chunk, batch {b}, ms"] = median_ms(lambda: policy.sample(observation(b)), args.repeats)
    rows["embed, batch 1, ms"] = median_ms(lambda: policy.embed(observation(1)), args.repeats)
    pre = get_preset("cpu").pretrain.train
    rows[f"pretraining step (batch {pre.batch_size}, {pre.flow_samples} flow samples), ms"] = train_step_ms(
        GeneralistPolicy.load(folder), pre.batch_size, pre.flow_samples, max(10, args.repeats // 10))
    stage1 = get_preset("cpu").stage1
    lora = add_lora(GeneralistPolicy.load(folder), stage1)
    rows[f"Stage I step (LoRA r={stage1.lora_rank}, batch {stage1.train.batch_size}), ms"] = train_step_ms(
        lora, stage1.train.batch_size, 1, args.repeats // 2)
    lora.eval()
    rows["sample one chunk with LoRA (unmerged), batch 1, ms"] = median_ms(lambda: lora.sample(observation(1)), args.repeats)
    report = folder.parent / "report.json" if (folder.parent / "report.json").exists() else folder / "report.json"
    if report.exists():
        data = json.loads(report.read_text())
        rows["pretraining: demo collection, min"] = data["collect_seconds"] / 60
        rows["pretraining: training, min"] = data["train_seconds"] / 60
    shown = os.path.relpath(args.policy) if Path(args.policy).resolve().is_relative_to(Path.cwd()) else args.policy
    lines = ["# Generalist costs", "", f"`python benchmarks/generalist_speed.py --policy {shown}`", "",
             f"{time.strftime('%Y-%m-%d')}, {platform.machine()}, {torch.get_num_threads()} torch threads, torch {torch.__version__}",
             "", "| quantity | value |", "|---|---|"]
    lines += [f"| {k} | {v:,.0f} |" if k == "parameters" else f"| {k} | {v:.2f} |" for k, v in rows.items()]
    text = "\n".join(lines) + "\n"
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
