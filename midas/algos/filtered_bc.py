"""Filtered BC baseline (paper appendix "Baselines / Filtered BC"): rounds of rollouts, keep the successes, re-clone.

Each round: (1) N rollouts of the current policy, (2) keep those that succeed, adding them to every success so far
(cumulative) and the K demonstrations, (3) M Stage I gradient steps (the same LoRA adapters and head, flow matching)
on that set, starting from the previous round's weights. The policy is evaluated every few rounds for the learning
curve, and with the protocol's episodes at the end.

Run folder (resumable by round): ``config.json``, ``metrics.jsonl``, ``learning_curve.png``, ``policy/`` (the
current Stage I policy), ``successes/`` (the kept rollouts, a midas dataset), ``state.json``, ``final_eval.json``.
config.json, the policy's config.json and final_eval.json carry the ``provenance`` of the invocation that wrote them
(config.json lists each resume's under ``resumed``).

A round is committed by state.json (its counters and the number of metrics lines logged by then); until then its
Stage I training (``round-R/``, resumable), its rows and its policy (``round-R/policy``, moved to ``policy/`` after
the commit) may be redone, so that an interrupted run resumes to the state of an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path
from typing import Any

from tqdm import tqdm

from midas.algos.stage1 import make_trainable
from midas.policies.folders import shipped_folder
from midas.policies.stage1_policy import load_stage1, save_stage1_policy, stage1_base
from midas.config import Config, FlowTrainConfig
from midas.data.episodes import Episode, read_episodes, write_episodes
from midas.envs.resets import ResetDistribution
from midas.errors import MidasError
from midas.evaluation import EVAL_SEED_OFFSET, evaluate
from midas.flow_training import ChunkDataset, FlowTrainer
from midas.io import atomic_directory, atomic_write_json
from midas.provenance import capture, finish, record_resume
from midas.runs import RunLog, plot_learning_curve

COLLECT_SEED_OFFSET = 10_000  # round r collects with seed 10,000 (r + 1) + run seed: never an evaluation seed


def round_train_config(config: Config) -> FlowTrainConfig:
    """One round's Stage I training: the table's steps, batch and learning rates; the pi0.5 schedule (50 warmup steps,
    cosine over 100,000 steps, so nearly constant within a round)."""
    f = config.filtered_bc
    return dataclasses.replace(config.stage1.train, steps=f.steps_per_round, batch_size=f.batch_size,
                               peak_lr=f.peak_lr, min_lr=f.min_lr, warmup_steps=50, decay_steps=100_000)


def check_filtered_bc(config: Config) -> None:
    """Refuse a round schedule that cannot run (checked before a run folder is written, and by the run)."""
    f = config.filtered_bc
    if min(f.rounds, f.rollouts_per_round, f.steps_per_round, f.eval_every_rounds) < 1:
        raise MidasError("filtered_bc.rounds, rollouts_per_round, steps_per_round and eval_every_rounds must be"
                         " positive integers.")


class FilteredBCRun:
    def __init__(self, stage1_folder: str | Path, task: str, reset: ResetDistribution, demos: list[Episode],
                 config: Config, run_dir: str | Path, seed: int, quiet: bool = False,
                 provenance: dict[str, Any] | None = None, tensorboard: bool = False):
        check_filtered_bc(config)
        self.config, self.task, self.reset, self.seed, self.quiet = config, task, reset, seed, quiet
        self.provenance = provenance or capture()  # this invocation's: the commit and load behind what it writes
        self.stage1_folder, self.run_dir = Path(stage1_folder) / "policy", Path(run_dir)
        if not (self.stage1_folder / "config.json").exists():
            self.stage1_folder = Path(stage1_folder)  # given the policy folder itself
        for episode in demos:
            if not episode.success or episode.task != task:
                raise MidasError(f"A demonstration ({episode.task}, seed {episode.seed}) is not a success of {task}:"
                                 " expected successful demos of the task.")
        self.demos = demos
        self.state_path = self.run_dir / "state.json"
        # wall_seconds: the finished rounds' wall-clock, summed over resumed invocations (like the online loop's)
        self.state: dict[str, Any] = {"round": 0, "env_steps": 0, "primitive_steps": 0, "episodes": 0, "kept": 0,
                                      "wall_seconds": 0.0}
        self.log = RunLog(self.run_dir, lambda: {
            "env_steps": self.state["env_steps"], "primitive_steps": self.state["primitive_steps"],
            "episode": self.state["episodes"], "round": self.state["round"]}, tensorboard)
        if self.state_path.exists():
            self.state = {"wall_seconds": 0.0, **json.loads(self.state_path.read_text())}
            if "metrics_lines" in self.state:  # drop the rows of an uncommitted round (older runs kept no count)
                self.log.cut(self.state["metrics_lines"])
            if self.state["round"] > 0:
                self._publish(self.state["round"] - 1)
            record_resume(self.run_dir / "config.json", self.provenance)
        else:  # a new run, or one interrupted in its first round: it starts over, and so does its log
            self.run_dir.mkdir(parents=True, exist_ok=True)
            self.log.cut(0)
            atomic_write_json(self.run_dir / "config.json", {"task": task, "seed": seed, "reset": reset.describe(),
                                                            "demos": len(demos), "config": config.to_dict(),
                                                            "provenance": self.provenance})
        self.log.start_clock(self.state["wall_seconds"])  # on top of the saved value on resume

    def policy_folder(self) -> Path:
        return self.run_dir / "policy" if self.state["round"] > 0 else self.stage1_folder

    def successes(self) -> list[Episode]:
        """The rollouts kept by the finished rounds (a round that crashed after writing its own is not counted)."""
        folder = self.run_dir / "successes"
        kept = read_episodes(folder) if (folder / "meta" / "info.json").exists() else []
        return kept[:self.state["kept"]]

    def wall_seconds(self) -> float:
        """The finished rounds' wall-clock and this round's so far, summed over invocations (``runs.RunLog``)."""
        return self.log.seconds()

    def _evaluate(self, policy, episodes: int) -> dict[str, Any]:
        return evaluate(policy, self.task, episodes, self.reset, seed=EVAL_SEED_OFFSET + self.seed,
                        env_config=self.config.env, quiet=True).to_dict()

    def _curve_evaluation(self, policy) -> None:
        result = self._evaluate(policy, self.config.stage2.curve_eval_episodes)
        self.log.log({"phase": "eval", "success_rate": result["success_rate"], "ci95": result["ci95"],
                      "mean_length": result["mean_length"]})

    def train(self) -> dict[str, Any]:
        f = self.config.filtered_bc
        with tqdm(total=f.rounds, initial=self.state["round"], desc="filtered BC", unit="round",
                  disable=self.quiet) as bar:
            while self.state["round"] < f.rounds:
                self.run_round()
                bar.update(1)
                bar.set_postfix(kept=self.state["kept"])
        plot_learning_curve(self.run_dir, f"Filtered BC on {self.task}")
        return self.final_evaluation()

    def run_round(self) -> None:
        """Collect, filter, retrain, evaluate when due, then commit (state.json) and publish the policy; a round
        interrupted before its commit is redone from its start (its Stage I steps resume from ``round-R/``)."""
        f, r = self.config.filtered_bc, self.state["round"]
        policy = load_stage1(self.policy_folder())
        if r == 0:
            self._curve_evaluation(policy)
        rollouts: list[Episode] = []
        evaluate(policy, self.task, f.rollouts_per_round, self.reset, seed=COLLECT_SEED_OFFSET * (r + 1) + self.seed,
                 env_config=self.config.env, quiet=True, record=rollouts)
        kept = self.successes() + [ep for ep in rollouts if ep.success]
        data = ChunkDataset.from_episodes(self.demos + kept, policy.chunk_size)
        make_trainable(policy)
        train_dir = self.run_dir / f"round-{r}"
        trainer = FlowTrainer(policy, data, round_train_config(self.config), train_dir, self.seed + r)
        trainer.train(desc=f"round {r}", quiet=True)
        trainer.use_final_weights()
        policy.eval()
        meta = json.loads((self.policy_folder() / "config.json").read_text())
        if r == 0 and meta.get("base") is not None and shipped_folder(meta["base"]) is None:
            # a base given by path: the copy lives elsewhere, so name the base absolutely
            meta["base"] = str(stage1_base(self.stage1_folder, meta).resolve())
        meta.update({"filtered_bc_round": r + 1, "demonstrations": len(self.demos) + len(kept),
                     "steps": meta.get("steps", 0) + trainer.step, "provenance": finish(self.provenance)})
        self.state.update(round=r + 1, env_steps=self.state["env_steps"] + sum(-(-ep.length // policy.chunk_size)
                                                                                 for ep in rollouts),
                          primitive_steps=self.state["primitive_steps"] + sum(ep.length for ep in rollouts),
                          episodes=self.state["episodes"] + len(rollouts), kept=len(kept))
        self.log.log({"phase": "round", "round_successes": sum(ep.success for ep in rollouts), "kept": len(kept)})
        if (r + 1) % f.eval_every_rounds == 0 or r + 1 == f.rounds:
            self._curve_evaluation(policy)
        if kept:
            write_episodes(self.run_dir / "successes", kept, overwrite=True)  # read back up to the committed count
        save_stage1_policy(policy, meta, train_dir / "policy")
        self.state.update(self.log.commit())  # wall_seconds and metrics_lines
        atomic_write_json(self.state_path, self.state)  # the commit
        self._publish(r)

    def _publish(self, r: int) -> None:
        """Make committed round ``r``'s policy the run's ``policy/`` and drop its training folder (again on resume, if
        the run was interrupted in between)."""
        done = self.run_dir / f"round-{r}" / "policy"
        if done.exists():
            with atomic_directory(self.run_dir / "policy", overwrite=True) as tmp:
                shutil.copytree(done, tmp, dirs_exist_ok=True)
        shutil.rmtree(self.run_dir / f"round-{r}", ignore_errors=True)

    def final_evaluation(self) -> dict[str, Any]:
        path = self.run_dir / "final_eval.json"
        if not path.exists():
            result = self._evaluate(load_stage1(self.policy_folder()), self.config.stage2.eval_episodes)
            atomic_write_json(path, result | {"provenance": finish(self.provenance)})
        return json.loads(path.read_text())

