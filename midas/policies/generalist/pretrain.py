"""``midas pretrain``: build the embedded generalist from scripted experts on many tasks of one environment family.

The tasks' family (Meta-World's ML45-train, or LIBERO-Object and LIBERO-Spatial) gives the model its state tokens,
state and action sizes (``GeneralistConfig.for_env``), the reset its demonstrations and evaluations start from
(``full``: full randomization on Meta-World, a canonical init state drawn by the seed on LIBERO), and the
instructions that ship with the checkpoint (every task of the family, paraphrases included).

Phases, each resumable (a finished phase is skipped when the same command runs again on the same folder)::

    OUT/demos/<task>/         scripted demonstrations from the family's full reset (LeRobot v3.0 datasets)
    OUT/train/                metrics.jsonl (loss curve) and state/ (resumable training state)
    OUT/policy/               the pretrained generalist (safetensors + config.json)
    OUT/eval/<task>.json      per-task evaluation, the same reset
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
from midas.data.episodes import Episode, read_episodes, read_info, write_episodes
from midas.envs.experts import collect_demonstrations
from midas.envs.base import EnvFamily
from midas.envs.registry import env_spec, make_env, resolve_tasks, tasks_family
from midas.errors import MidasError
from midas.evaluation import EvalResult, evaluate
from midas.flow_training import ChunkDataset, FlowTrainer, plot_loss, read_metrics
from midas.io import atomic_write_json, atomic_write_text
from midas.policies.generalist.model import GeneralistConfig, GeneralistPolicy

HELD_OUT = {"ML45-train": "ML45-test", "ML10-train": "ML10-test", "LIBERO-Object": "LIBERO-10",
            "LIBERO-Spatial": "LIBERO-10", "LIBERO-90-Long-scenes": "LIBERO-10"}
"""A pretraining split -> the split it holds out, evaluated zero-shot (LIBERO-Long is never pretrained on)."""
PRETRAIN_RESET = "full"  # every family's widest reset: Meta-World's full randomization, LIBERO's 50 init states


def held_out_tasks(spec: str, tasks: list[str]) -> list[str]:
    """The tasks evaluated zero-shot after pretraining on ``spec`` (a split, or splits and tasks separated by
    commas): the held-out split of each split it names, without the training ``tasks``; none for a list of tasks."""
    held = [task for part in spec.split(",") if part.strip() in HELD_OUT
            for task in resolve_tasks(HELD_OUT[part.strip()])]
    return [task for task in dict.fromkeys(held) if task not in tasks]


def task_seed(seed: int, task: str) -> int:
    """A per-task collection seed, stable under adding or removing other tasks."""
    return int(np.random.SeedSequence([seed, zlib.crc32(task.encode())]).generate_state(1)[0])


def collect_task_demos(out: Path, task: str, num: int, seed: int, env_config: EnvConfig,
                       family: EnvFamily, noise_std: float = 0.0) -> list[Episode]:
    """Scripted demos of ``task`` from the family's full reset, read back if this folder already holds enough
    collected with the same expert noise (a folder from other noise is refused, not mixed in)."""
    folder = out / "demos" / task
    if folder.exists():
        stored = read_info(folder).get("midas", {}).get("collection", {}).get("expert_noise_std", 0.0)
        if stored != noise_std:
            raise MidasError(f"{folder} holds demonstrations collected with expert noise std {stored}: expected"
                             f" {noise_std}, this run's; use another --out, or remove that folder.")
        episodes = read_episodes(folder)
        if len(episodes) >= num:
            return episodes[:num]
    env = make_env(task, family.parse_reset(PRETRAIN_RESET, task), env_config, seed=seed)
    result = collect_demonstrations(env, num, task_seed(seed, task), noise_std=noise_std)
    env.close()
    collection = {"task": task, "num": num, "seed": task_seed(seed, task), "reset": "full",
                  "attempts": result.attempts, "failures": result.failures}
    if noise_std:
        collection["expert_noise_std"] = noise_std
    write_episodes(folder, result.episodes, overwrite=True, extra_info={"collection": collection})
    return result.episodes


def pretrain(out: str | Path, tasks: list[str], config: PretrainConfig, model_config: GeneralistConfig | None = None,
             seed: int = 0, zero_shot_tasks: list[str] | None = None, env_config: EnvConfig | None = None,
             command: str = "", quiet: bool = False, tensorboard: bool = False,
             provenance: dict[str, Any] | None = None) -> dict[str, Any]:
    """Pretrain a generalist on ``tasks`` (all of one family) into ``out``; ``model_config`` defaults to the one
    ``GeneralistConfig.for_env`` builds for the family, ``env_config`` to the family's with the model's chunk length.

    ``provenance`` (midas.provenance.capture: commit, machine, start) goes into run.json; a resumed run keeps the
    first invocation's there and lists the later ones under ``resumed``."""
    family = tasks_family(tasks + list(zero_shot_tasks or []))
    if env_config is None:
        env_config = EnvConfig(**({"chunk_size": model_config.chunk_size} if model_config else {}))
    env_config = dataclasses.replace(env_config, family=family.name)  # the task names pick the family
    spec = env_spec(env_config)
    model_config = model_config or GeneralistConfig.for_env(spec)
    shapes = (model_config.state_dim, model_config.chunk_size, model_config.action_dim)
    if shapes != (spec.state_dim, *spec.chunk_shape):
        raise MidasError(f"The generalist's config takes {model_config.state_dim}-d states and makes chunks of"
                         f" {model_config.chunk_size} x {model_config.action_dim}: expected {spec.state_dim}-d states"
                         f" and chunks of {spec.chunk_size} x {spec.action_dim} for the {family.name} family's tasks.")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    record = {"command": command, "family": family.name, "tasks": tasks, "seed": seed,
              "pretrain": dataclasses.asdict(config), "model": dataclasses.asdict(model_config),
              "provenance": provenance, "resumed": []}
    if (out / "run.json").exists():  # a resume: the first invocation's provenance stays
        earlier = json.loads((out / "run.json").read_text())
        if earlier.get("provenance") is not None:
            record |= {"provenance": earlier["provenance"], "resumed": [*earlier.get("resumed", []), provenance]}
    atomic_write_json(out / "run.json", record)
    torch.manual_seed(seed)

    # 1. Demonstrations.
    started = time.time()
    episodes: list[Episode] = []
    for task in tqdm(tasks, desc="demos", unit="task", disable=quiet):
        episodes += collect_task_demos(out, task, config.demos_per_task, seed, env_config, family,
                                       config.expert_noise_std)
    collect_seconds = time.time() - started

    # 2. Multi-task flow matching.
    specs = {t: family.get_task(t) for t in family.tasks}  # LIBERO's tasks have no paraphrases
    instructions = {t: [specs[t].instruction, *(specs[t].paraphrases if config.paraphrases else ())] for t in tasks}
    data = ChunkDataset.from_episodes(episodes, model_config.chunk_size, instructions)
    policy = GeneralistPolicy(model_config)
    policy.set_state_normalization(*map(torch.from_numpy, data.state_statistics()))
    trainer = FlowTrainer(policy, data, config.train, out / "train", seed, tensorboard)
    trainer.train(desc="pretrain", quiet=quiet)
    trainer.use_final_weights()
    # every instruction of the family ships with the checkpoint (embedded in the same calls as before LIBERO, so that
    # a Meta-World checkpoint's cached embeddings are computed as they were)
    policy.encoder([specs[t].instruction for t in family.tasks])
    for t in family.tasks:
        if specs[t].paraphrases:
            policy.encoder(list(specs[t].paraphrases))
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
        result = evaluate(policy, task, config.eval_episodes, PRETRAIN_RESET, seed=seed, env_config=env_config,
                          quiet=True).to_dict()
        atomic_write_json(path, result)
        results[task] = result

    report = build_report(out, tasks, eval_tasks, results, trainer, data, len(episodes), collect_seconds, command,
                          config.expert_noise_std)
    return report


def build_report(out: Path, tasks, eval_tasks, results, trainer: FlowTrainer, data: ChunkDataset, num_episodes: int,
                 collect_seconds: float, command: str, expert_noise_std: float = 0.0) -> dict[str, Any]:
    metrics = read_metrics(out / "train")
    train_rates = [results[t]["success_rate"] for t, kind in eval_tasks if kind == "train"]
    zero_rates = [results[t]["success_rate"] for t, kind in eval_tasks if kind == "zero-shot"]
    size = (out / "policy" / "model.safetensors").stat().st_size
    report = {
        "command": command, "date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}, {torch.get_num_threads()} torch threads",
        "tasks": tasks, "demonstrations": num_episodes, "expert_noise_std": expert_noise_std, "samples": len(data),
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
             f"- {len(tasks)} tasks, {num_episodes} demonstrations, {len(data)} (state, chunk) samples; demos collected in {collect_seconds / 60:.1f} min"
             + (f" with expert action noise std {expert_noise_std} (held per chunk)" if expert_noise_std else ""),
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
