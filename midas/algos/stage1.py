"""Stage I: behaviour cloning of the generalist on K demonstrations (paper appendix "BC Implementation").

LoRA adapters (peft; rank 32, alpha 32) go on the backbone's attention and feed-forward layers; the action head is
trained fully; every other weight stays frozen. The loss is the generalist's own flow-matching loss, through the shared
:class:`midas.flow_training.FlowTrainer` (AdamW 0.9/0.95, cosine with warmup, clip 1.0). The policy folder it writes
(adapters and head on top of the base checkpoint) is ``midas.policies.stage1_policy``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from midas.config import StageIConfig
from midas.data.episodes import Episode
from midas.flow_training import ChunkDataset, FlowTrainer, plot_loss
from midas.envs.registry import tasks_family
from midas.policies.folders import (DEFAULT_GENERALIST, SHIPPED_GENERALISTS, STAGE1_TYPE, default_generalist,
                                    shipped_reference)
from midas.policies.generalist.model import GeneralistConfig, GeneralistPolicy
from midas.policies.language import InstructionEncoder
from midas.policies.stage1_policy import (FORMAT_VERSION, add_lora, file_sha256, head_parameters,
                                          save_stage1_policy)
from midas.provenance import finish


def train_stage1(base_path: Path | None, episodes: list[Episode], config: StageIConfig, out: str | Path, seed: int,
                 quiet: bool = False, provenance: dict[str, Any] | None = None,
                 tensorboard: bool = False) -> GeneralistPolicy:
    """Fine-tune the base checkpoint (with none, the generalist shipped for the demonstrations' family) on
    ``episodes``; write ``OUT/policy`` (resumable through ``OUT/train``)."""
    out = Path(out)
    tasks = sorted({ep.task for ep in episodes})
    family = tasks_family(tasks).name if base_path is None else None
    base_folder = Path(base_path) if base_path is not None else default_generalist(family)
    policy = GeneralistPolicy.load(base_folder)
    torch.manual_seed(seed)
    add_lora(policy, config)
    data = ChunkDataset.from_episodes(episodes, policy.chunk_size)
    recentered = (policy.recenter_state_normalization(torch.from_numpy(data.states), config.state_recenter_sd,
                                                      config.state_recenter_std)
                  if config.state_recenter_sd > 0 else [])
    trainer = FlowTrainer(policy, data, config.train, out / "train", seed, tensorboard)
    trainer.train(desc=f"stage I {','.join(tasks)}", quiet=quiet)
    trainer.use_final_weights()
    meta = {"type": STAGE1_TYPE, "format_version": FORMAT_VERSION,
            "base": shipped_reference(family) if base_path is None else str(base_path),
            "base_sha256": file_sha256(base_folder / "model.safetensors"),
            "stage1": dataclasses.asdict(config), "tasks": tasks, "demonstrations": len(episodes),
            "demo_seeds": [ep.seed for ep in episodes], "recentered_state_values": recentered,
            "seed": seed, "steps": trainer.step,
            "train_seconds": round(trainer.seconds, 1), "provenance": finish(provenance)}
    save_stage1_policy(policy, meta, out / "policy")
    plot_loss(out / "train", out / "loss.png", f"Stage I on {len(episodes)} demo(s) of {', '.join(tasks)}")
    return policy


def make_trainable(policy: GeneralistPolicy) -> GeneralistPolicy:
    """Unfreeze the LoRA adapters and the head of a loaded Stage I policy (what Stage I trains), in place."""
    for name, p in policy.named_parameters():
        if "lora_" in name:
            p.requires_grad_(True)
    for name in policy.head_modules():
        for p in head_parameters(policy, name):
            p.requires_grad_(True)
    return policy.train()


def train_from_scratch(episodes: list[Episode], config: StageIConfig, out: str | Path, seed: int,
                       model_config: GeneralistConfig | None = None, quiet: bool = False,
                       tensorboard: bool = False) -> GeneralistPolicy:
    """The comparison of the issue: the generalist's architecture, randomly initialised, trained fully on ``episodes``.

    Same loss, optimiser, schedule and steps as Stage I; state normalisation from the demonstrations; the instruction
    embeddings are taken from the cache of the family's shipped generalist, so no language model is loaded.
    """
    out = Path(out)
    torch.manual_seed(seed)
    shipped = SHIPPED_GENERALISTS.get(tasks_family(sorted({ep.task for ep in episodes})).name, DEFAULT_GENERALIST)
    cache = GeneralistPolicy.load(shipped).encoder.cache if (shipped / "config.json").exists() else None
    policy = GeneralistPolicy(model_config or GeneralistConfig(), InstructionEncoder(cache))
    data = ChunkDataset.from_episodes(episodes, policy.chunk_size)
    policy.set_state_normalization(*map(torch.from_numpy, data.state_statistics()))
    trainer = FlowTrainer(policy, data, config.train, out / "train", seed, tensorboard)
    trainer.train(desc="from scratch", quiet=quiet)
    trainer.use_final_weights()
    policy.save_atomic(out / "policy")
    plot_loss(out / "train", out / "loss.png", f"from scratch on {len(episodes)} demo(s)")
    return policy
