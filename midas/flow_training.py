"""Flow-matching training of a base policy on demonstrations: shared by pretraining and Stage I.

One loop: task-balanced batches of (state, instruction, next C actions), AdamW, linear warmup then cosine decay,
gradient-norm clipping, an optional EMA of the weights, a loss curve in ``metrics.jsonl`` and a resumable state folder.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from midas import stop
from midas.checkpoint import (load_optimizer_state, load_state, numpy_rng_state, optimizer_state, restore_numpy_rng,
                              save_state)
from midas.config import FlowTrainConfig
from midas.data.episodes import Episode
from midas.errors import MidasError, reason
from midas.io import recover_directory
from midas.runs import MetricsLog


@dataclass
class ChunkDataset:
    """Every (state, next-C-actions) pair of a set of episodes, grouped by task for task-balanced sampling.

    A chunk that runs past an episode's end repeats its last action: the episode ended on success, after which any
    action is fine, and repeating keeps the chunk inside the demonstrated motion.
    """

    states: np.ndarray  # [N, S] float32
    chunks: np.ndarray  # [N, C, A] float32
    task_ids: np.ndarray  # [N] int
    task_names: list[str]
    instructions: list[list[str]]  # per task: the texts a sample's instruction is drawn from

    @classmethod
    def from_episodes(cls, episodes: Sequence[Episode], chunk_size: int,
                      instructions: dict[str, list[str]] | None = None) -> ChunkDataset:
        if not episodes:
            raise MidasError("No episodes to train on: expected at least one demonstration.")
        names = sorted({ep.task for ep in episodes})
        states, chunks, ids = [], [], []
        for ep in episodes:
            T = ep.length
            padded = np.concatenate([ep.actions, np.repeat(ep.actions[-1:], chunk_size - 1, axis=0)])
            index = np.arange(T)[:, None] + np.arange(chunk_size)[None]
            states.append(ep.states[:T])
            chunks.append(padded[index])
            ids.append(np.full(T, names.index(ep.task)))
        texts = []
        for name in names:
            own = sorted({ep.instruction for ep in episodes if ep.task == name})
            texts.append(list(instructions[name]) if instructions and name in instructions else own)
        return cls(np.concatenate(states).astype(np.float32), np.concatenate(chunks).astype(np.float32),
                   np.concatenate(ids), names, texts)

    def __post_init__(self) -> None:
        self._order = np.argsort(self.task_ids, kind="stable")
        self._counts = np.bincount(self.task_ids, minlength=len(self.task_names))
        self._starts = np.concatenate([[0], np.cumsum(self._counts)[:-1]])

    def __len__(self) -> int:
        return len(self.states)

    def sample(self, rng: np.random.Generator, batch_size: int) -> dict[str, Any]:
        """A batch with tasks drawn uniformly, then a step uniformly within the task."""
        task = rng.integers(len(self.task_names), size=batch_size)
        rows = self._order[self._starts[task] + (rng.random(batch_size) * self._counts[task]).astype(np.int64)]
        texts = [self.instructions[t][rng.integers(len(self.instructions[t]))] for t in task]
        return {"obs": {"state": torch.from_numpy(self.states[rows]), "instruction": texts},
                "chunk": torch.from_numpy(self.chunks[rows])}

    def state_statistics(self) -> tuple[np.ndarray, np.ndarray]:
        return self.states.mean(axis=0), self.states.std(axis=0)


def learning_rate(step: int, config: FlowTrainConfig) -> float:
    """Linear warmup to ``peak_lr``, then a cosine to ``min_lr`` over ``decay_steps``, then ``min_lr``."""
    if step < config.warmup_steps:
        return config.peak_lr * (step + 1) / config.warmup_steps
    progress = min(1.0, (step - config.warmup_steps) / max(1, config.decay_steps))
    return config.min_lr + 0.5 * (config.peak_lr - config.min_lr) * (1 + math.cos(math.pi * progress))


def check_train_config(config: FlowTrainConfig) -> None:
    for name in ("steps", "batch_size", "flow_samples", "log_every", "checkpoint_every"):
        if getattr(config, name) <= 0:
            raise MidasError(f"Training {name} is {getattr(config, name)}: expected a positive integer.")
    if not 0.0 <= config.ema_decay < 1.0:
        raise MidasError(f"ema_decay is {config.ema_decay}: expected a value in [0, 1).")


class FlowTrainer:
    """Trains ``model``'s parameters that require grad with ``model.loss`` on a :class:`ChunkDataset`.

    ``run_dir`` receives ``metrics.jsonl`` and the resumable ``state/`` folder; constructing the trainer on a run
    folder that already has a state resumes from it (weights, EMA, optimizer, RNG states, step).
    """

    def __init__(self, model: nn.Module, data: ChunkDataset, config: FlowTrainConfig, run_dir: str | Path, seed: int,
                 tensorboard: bool = False):
        check_train_config(config)
        self.model, self.data, self.config = model, data, config
        self.run_dir = Path(run_dir)
        # one row per log_every steps; with tensorboard, its loss and lr against the step too (midas.runs)
        self.metrics = MetricsLog(self.run_dir / "metrics.jsonl", tensorboard, x="step", skip=["seconds"])
        self.params = {name: p for name, p in model.named_parameters() if p.requires_grad}
        if not self.params:
            raise MidasError("The model has no trainable parameters: expected some with requires_grad.")
        self.optimizer = torch.optim.AdamW(list(self.params.values()), lr=config.peak_lr, betas=config.betas,
                                           weight_decay=config.weight_decay, fused=True)
        self.ema = ({name: p.detach().clone() for name, p in self.params.items()} if config.ema_decay > 0 else None)
        self.rng = np.random.default_rng(seed)
        torch.manual_seed(seed)
        self.step = 0
        self.seconds = 0.0
        self.window: list[float] = []  # the losses of the steps since the last logged line
        recover_directory(self.run_dir / "state")
        if (self.run_dir / "state").exists():
            self._resume()

    # -- state ---------------------------------------------------------------------------------------------------------
    def _save(self) -> None:
        tensors = {f"param.{n}": p for n, p in self.params.items()}
        if self.ema is not None:
            tensors.update({f"ema.{n}": v for n, v in self.ema.items()})
        opt_tensors, opt_meta = optimizer_state(self.optimizer, "optim")
        tensors.update(opt_tensors)
        tensors["rng.torch"] = torch.get_rng_state()
        save_state(self.run_dir / "state", tensors, {
            "step": self.step, "seconds": self.seconds, "optimizer": opt_meta, "window": self.window,
            "numpy_rng": numpy_rng_state(self.rng), "config": self.config.__dict__ | {"betas": list(self.config.betas)}})

    def _resume(self) -> None:
        folder = self.run_dir / "state"
        tensors, state = load_state(folder, "midas's flow-matching trainer")
        missing = [n for n in self.params if f"param.{n}" not in tensors]
        if missing:
            raise MidasError(f"The training state in {str(self.run_dir)!r} lacks {missing[:3]}: expected a state of"
                             " this model (same architecture and trainable parameters).")
        try:
            with torch.no_grad():
                for n, p in self.params.items():
                    p.copy_(tensors[f"param.{n}"])
                if self.ema is not None:
                    for n in self.ema:
                        self.ema[n].copy_(tensors[f"ema.{n}"])
            load_optimizer_state(self.optimizer, "optim", tensors, state["optimizer"])
            torch.set_rng_state(tensors["rng.torch"])
            restore_numpy_rng(self.rng, state["numpy_rng"])
            self.step, self.seconds = int(state["step"]), float(state["seconds"])
            self.window = [float(x) for x in state.get("window", [])]  # absent in states from before it was kept
        except (KeyError, TypeError, ValueError, RuntimeError, IndexError, AttributeError) as error:
            why = reason(error)
            raise MidasError(f"The training state in {str(folder)!r} does not fit this trainer ({why}): expected a"
                             " state of this model, written by midas.") from None
        if self.metrics.path.exists():  # drop the rows logged after the saved state (and a line a kill cut short)
            self.metrics.replace(logged_until(self.metrics.path, self.step))

    # -- loop ----------------------------------------------------------------------------------------------------------
    def train(self, desc: str = "train", quiet: bool = False) -> None:
        """Run up to ``config.steps``; safe to call again after an interruption."""
        config = self.config
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.model.train()
        with tqdm(total=config.steps, initial=self.step, desc=desc, unit="step", disable=quiet) as bar:
            while self.step < config.steps:
                started = time.perf_counter()
                lr = learning_rate(self.step, config)
                for group in self.optimizer.param_groups:
                    group["lr"] = lr
                loss = self.model.loss(self.data.sample(self.rng, config.batch_size), flow_samples=config.flow_samples)
                if not torch.isfinite(loss):
                    raise MidasError(f"The flow-matching loss became {loss.item()} at step {self.step}: expected a finite"
                                     " value (lower the learning rate?).")
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(list(self.params.values()), config.grad_clip)
                self.optimizer.step()
                if self.ema is not None:
                    with torch.no_grad():
                        torch._foreach_lerp_(list(self.ema.values()), list(self.params.values()), 1 - config.ema_decay)
                self.step += 1
                self.seconds += time.perf_counter() - started
                self.window.append(loss.item())
                bar.update(1)
                if self.step % config.log_every == 0 or self.step == config.steps:
                    mean = float(np.mean(self.window))
                    self.metrics.append({"step": self.step, "loss": mean, "lr": lr, "seconds": round(self.seconds, 2)})
                    bar.set_postfix(loss=f"{mean:.4f}")
                    self.window = []
                if self.step % config.checkpoint_every == 0 or self.step == config.steps:
                    self._save()
                elif stop.requested():  # a safe point: SIGINT or SIGTERM under midas.stop.on_signals
                    self._save()
                if stop.requested():
                    raise stop.Interrupted(stop.requested(), self.run_dir / "state")
        self.model.eval()

    def final_weights(self) -> dict[str, torch.Tensor]:
        """The weights to ship: the EMA if enabled, else the current ones (names as in ``model.named_parameters``)."""
        return self.ema if self.ema is not None else {n: p.detach() for n, p in self.params.items()}

    def use_final_weights(self) -> None:
        with torch.no_grad():
            for n, value in self.final_weights().items():
                self.params[n].copy_(value)


def logged_until(metrics: Path, step: int) -> list[str]:
    """The lines of a trainer's metrics.jsonl up to ``step``; a line cut short by a kill ends the log there."""
    lines = []
    for line in Path(metrics).read_text(errors="replace").splitlines():
        try:
            row = json.loads(line)
            if row["step"] > step:
                break
        except (ValueError, KeyError, TypeError):
            break
        lines.append(line)
    return lines


def read_metrics(run_dir: str | Path) -> list[dict[str, Any]]:
    return MetricsLog(Path(run_dir) / "metrics.jsonl").rows()


def plot_loss(run_dir: str | Path, out: str | Path, title: str) -> None:
    """Loss against step, log scale, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_metrics(run_dir)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([r["step"] for r in rows], [r["loss"] for r in rows])
    ax.set_yscale("log")
    ax.set_xlabel("gradient step")
    ax.set_ylabel("flow-matching loss")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out = Path(out)
    tmp = out.with_name(f".{out.name}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(out)
