"""``midas pretrain``: build the embedded generalist from scripted experts on many Meta-World tasks.

Phases, each resumable (a finished phase is skipped when the same command runs again on the same folder)::

    OUT/demos/<task>/         scripted demonstrations at full randomization (LeRobot v3.0 datasets)
    OUT/train/                metrics.jsonl (loss curve) and state/ (resumable training state)
    OUT/policy/               the pretrained generalist (safetensors + config.json)
    OUT/eval/<task>.json      per-task evaluation, full randomization
    OUT/report.{md,json}      the training and evaluation report;  OUT/loss.png  the loss curve
"""

from __future__ import annotations

import dataclasses
import json
import platform
import time
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from midas.config import EnvConfig, PretrainConfig
from midas.data.episodes import Episode, read_episodes, write_episodes
from midas.envs.experts import collect_demonstrations
from midas.envs.registry import make_env
from midas.envs.resets import FullReset
from midas.envs.tasks import TASKS
from midas.evaluation import EvalResult, evaluate
from midas.flow_training import ChunkDataset, FlowTrainer, plot_loss, read_metrics
from midas.io import atomic_write_json, atomic_write_text
from midas.policies.generalist.model import GeneralistConfig, GeneralistPolicy

HELD_OUT = {"ML45-train": "ML45-test", "ML10-train": "ML10-test"}


def task_seed(seed: int, task: str) -> int:
    """A per-task collection seed, stable under adding or removing other tasks."""
    return int(np.random.SeedSequence([seed, zlib.crc32(task.encode())]).generate_state(1)[0])


def collect_task_demos(out: Path, task: str, num: int, seed: int, env_config: EnvConfig) -> list[Episode]:
    """Scripted demos of ``task`` at full randomization, read back if this folder already holds enough."""
    folder = out / "demos" / task
    if folder.exists():
        episodes = read_episodes(folder)
        if len(episodes) >= num:
            return episodes[:num]
    env = make_env(task, FullReset(), env_config, seed=seed)
    result = collect_demonstrations(env, num, task_seed(seed, task))
    env.close()
    write_episodes(folder, result.episodes, overwrite=True,
                   extra_info={"collection": {"task": task, "num": num, "seed": task_seed(seed, task), "reset": "full",
                                              "attempts": result.attempts, "failures": result.failures}})
    return result.episodes


def pretrain(out: str | Path, tasks: list[str], config: PretrainConfig, model_config: GeneralistConfig,
             seed: int = 0, zero_shot_tasks: list[str] | None = None, env_config: EnvConfig | None = None,
             command: str = "", quiet: bool = False, tensorboard: bool = False) -> dict[str, Any]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    env_config = env_config or EnvConfig(chunk_size=model_config.chunk_size)
    atomic_write_json(out / "run.json", {"command": command, "tasks": tasks, "seed": seed,
                                         "pretrain": dataclasses.asdict(config),
                                         "model": dataclasses.asdict(model_config)})
    torch.manual_seed(seed)

    # 1. Demonstrations.
    started = time.time()
    episodes: list[Episode] = []
    for task in tqdm(tasks, desc="demos", unit="task", disable=quiet):
        episodes += collect_task_demos(out, task, config.demos_per_task, seed, env_config)
    collect_seconds = time.time() - started

    # 2. Multi-task flow matching.
    instructions = ({t: [TASKS[t].instruction, *TASKS[t].paraphrases] for t in tasks} if config.paraphrases
                    else {t: [TASKS[t].instruction] for t in tasks})
    data = ChunkDataset.from_episodes(episodes, model_config.chunk_size, instructions)
    policy = GeneralistPolicy(model_config)
    policy.set_state_normalization(*map(torch.from_numpy, data.state_statistics()))
    trainer = FlowTrainer(policy, data, config.train, out / "train", seed, tensorboard)
    trainer.train(desc="pretrain", quiet=quiet)
    trainer.use_final_weights()
    policy.encoder([TASKS[t].instruction for t in TASKS])  # every known instruction ships with the checkpoint
    for t in TASKS:
        policy.encoder(list(TASKS[t].paraphrases))
    policy.save_atomic(out / "policy")
    plot_loss(out / "train", out / "loss.png", f"pretraining on {len(tasks)} tasks")

    # 3. Per-task evaluation (each task's file is its checkpoint).
    results: dict[str, EvalResult | dict] = {}
    eval_tasks = [(t, "train") for t in tasks] + [(t, "zero-shot") for t in (zero_shot_tasks or []) if t not in tasks]
    for task, _ in tqdm(eval_tasks, desc="evaluate", unit="task", disable=quiet):
        path = out / "eval" / f"{task}.json"
        if path.exists():
            results[task] = json.loads(path.read_text())
            continue
        result = evaluate(policy, task, config.eval_episodes, FullReset(), seed=seed, env_config=env_config,
                          quiet=True).to_dict()
        atomic_write_json(path, result)
        results[task] = result

    report = build_report(out, tasks, eval_tasks, results, trainer, data, len(episodes), collect_seconds, command)
    return report


def build_report(out: Path, tasks, eval_tasks, results, trainer: FlowTrainer, data: ChunkDataset, num_episodes: int,
                 collect_seconds: float, command: str) -> dict[str, Any]:
    metrics = read_metrics(out / "train")
    train_rates = [results[t]["success_rate"] for t, kind in eval_tasks if kind == "train"]
    zero_rates = [results[t]["success_rate"] for t, kind in eval_tasks if kind == "zero-shot"]
    size = (out / "policy" / "model.safetensors").stat().st_size
    report = {
        "command": command, "date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}, {torch.get_num_threads()} torch threads",
        "tasks": tasks, "demonstrations": num_episodes, "samples": len(data),
        "collect_seconds": round(collect_seconds, 1), "train_seconds": round(trainer.seconds, 1),
        "steps": trainer.step, "final_loss": metrics[-1]["loss"] if metrics else None,
        "checkpoint_bytes": size, "parameters": sum(p.numel() for p in trainer.model.parameters()),
        "mean_train_success": float(np.mean(train_rates)) if train_rates else None,
        "mean_zero_shot_success": float(np.mean(zero_rates)) if zero_rates else None,
        "per_task": {t: {"kind": kind, "success_rate": results[t]["success_rate"], "ci95": results[t]["ci95"],
                         "mean_length": results[t]["mean_length"], "episodes": results[t]["episodes"]}
                     for t, kind in eval_tasks},
    }
    atomic_write_json(out / "report.json", report)
    lines = ["# Pretraining report", "", f"Command: `{command}`", "",
             f"- date {report['date']}, machine {report['machine']}",
             f"- {len(tasks)} tasks, {num_episodes} demonstrations, {len(data)} (state, chunk) samples; demos collected in {collect_seconds / 60:.1f} min",
             f"- {trainer.step} steps in {trainer.seconds / 60:.1f} min of training; final loss {report['final_loss']:.4f}"
             if report["final_loss"] is not None else "- no training steps logged",
             f"- {report['parameters']:,} parameters, checkpoint {size / 1e6:.1f} MB",
             f"- mean success on training tasks: {100 * report['mean_train_success']:.1f} %" if train_rates else "",
             f"- mean zero-shot success on held-out tasks: {100 * report['mean_zero_shot_success']:.1f} %" if zero_rates else "",
             "", "| task | split | success % | 95 % CI | mean length |", "|---|---|---|---|---|"]
    for t, kind in eval_tasks:
        r = results[t]
        lines.append(f"| {t} | {kind} | {100 * r['success_rate']:.0f} | {100 * r['ci95'][0]:.0f}-{100 * r['ci95'][1]:.0f}"
                     f" | {r['mean_length']:.0f} |")
    atomic_write_text(out / "report.md", "\n".join(lines) + "\n")
    return report
