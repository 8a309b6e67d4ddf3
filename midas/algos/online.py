"""The one online loop of Stage II (Algorithm 1, lines 3-24), shared by MiDAS and the RL baselines (DICE-RL, DSRL).

The algorithm (``stage2.algorithm``, see ``midas.algos.agent`` and ``algorithms``) sizes the phases and supplies the
acting and the updates; the loop is the same for all. ``Stage2Run.train`` runs the phases in order, one method each
(``collect``, ``warmup``, ``online``), each resumable from the run folder (a checkpoint is taken at phase changes,
episode ends and every so many warmup steps; the metrics log and wall-clock are ``midas.runs.RunLog``)::

    collect   (first, if the algorithm asks: a demo warmup, warmup updates on the K demonstrations alone) then
              roll out pi_base^K for the schedule's collect chunks; B_warm = demos + rollouts (B and B_succ start
              from it)
    warmup    W offline steps, each ``warmup_updates`` critic TD updates and actor warmup updates on B_warm
    online    episodes of the agent's policy on top of pi_base^K; after each, its transitions go to B (and B_succ on
              success) and N x k updates follow (N chunks in the episode, k critic / actor updates per chunk)

Everything random comes from the run seed: episode ``i`` resets with ``episode_seed(seed, i)``; torch's and numpy's
generators are saved with each checkpoint, so a resumed run reaches the state of an uninterrupted one.

On SIGINT or SIGTERM (under ``midas.stop.on_signals``) the loop checkpoints at its next safe point and raises
``midas.stop.Interrupted``: after a collected episode, a warmup step, one chunk's share of an online episode's updates
(the updates still owed are kept in the state as ``pending``) or a step of a curve evaluation (taken back: the state is
saved as it was before the evaluation, which is made again on resume). The state folder is sealed
(``midas.checkpoint.seal``): a weights, replay or state file damaged, cut short or swapped is refused on resume.

Run folder: ``config.json`` (with the ``provenance`` of the invocation that made it, and of each resume under
``resumed``), ``metrics.jsonl`` (one line per episode and per evaluation), ``learning_curve.png``, ``state/`` (networks,
optimisers, replay, RNG, counters), ``final_eval.json`` (with the ``provenance`` of the invocation that wrote it) and,
once finished, ``policy/`` (the actor and a reference to pi_base^K: ``midas.algos.stage2_policy``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import save_file
from tqdm import tqdm

from midas import stop
from midas.algos.algorithms import make_agent, proprio_dim, proprio_state
from midas.algos.stage2_policy import AdaptedPolicy, FrozenBase, base_fingerprint, save_stage2_policy
from midas.checkpoint import load_optimizer_state, optimizer_state, read_state_json, read_tensors, seal
from midas.config import Config
from midas.data.episodes import Episode
from midas.data.replay import SuccessBalancedReplay, chunk_transition_spec, episode_to_chunks, returns_to_go
from midas.envs.experts import episode_seed
from midas.envs.registry import env_spec, make_env
from midas.errors import MidasError, reason
from midas.evaluation import EVAL_SEED_OFFSET, evaluate
from midas.io import atomic_directory, atomic_write_json, recover_directory
from midas.provenance import capture, finish, record_resume
from midas.runs import RunLog, plot_learning_curve

AGENT_FILE = "agent.safetensors"  # in state/: the agent's weights, optimiser tensors and torch's generator

def stage2_spec(state_dim: int, embed_dim: int, chunk_shape: tuple[int, int]):
    spec = chunk_transition_spec(state_dim, *chunk_shape)
    spec.update({"embedding": ((embed_dim,), "float32"), "next_embedding": ((embed_dim,), "float32"),
                 "base_chunk": (tuple(chunk_shape), "float32"), "next_base_chunk": (tuple(chunk_shape), "float32"),
                 "noise": (tuple(chunk_shape), "float32"),  # the flow noise the executed chunk came from (DSRL)
                 "mc_return": ((), "float32")})  # discounted return to the episode's end (DICE-RL's filter)
    return spec


def with_features(transitions: dict[str, np.ndarray], base: FrozenBase, instruction: str) -> dict[str, np.ndarray]:
    """Add the frozen embedding and one base chunk at each state and next state, and the return to go, to a
    demonstration's transitions (their noise is unknown: zeros)."""
    emb, chunk = base.features(transitions["state"], instruction)
    next_emb, next_chunk = base.features(transitions["next_state"], instruction)
    return transitions | {"embedding": emb.numpy(), "base_chunk": chunk.numpy(), "next_embedding": next_emb.numpy(),
                          "next_base_chunk": next_chunk.numpy(), "noise": np.zeros_like(chunk.numpy()),
                          "mc_return": returns_to_go(transitions["reward"], transitions["discount"])}


def check_chunk_shape(base_policy, config: Config) -> tuple[int, int]:
    """The base policy's chunk shape [C, A], refused unless it is the environment's (``env_spec``)."""
    shape, expected = tuple(base_policy.noise_shape), env_spec(config.env).chunk_shape
    if shape != expected:
        raise MidasError(f"The base policy makes chunks of shape {shape}: expected {expected} for this environment.")
    return shape


def check_stage2(base_policy, config: Config) -> None:
    """What a Stage2Run refuses about its base policy and its config (the agent's options), checked before a run
    folder is written: a bad ``--set stage2.*`` is found at once, not after Stage I or the collection."""
    make_agent(config, base_policy.embed_dim, check_chunk_shape(base_policy, config))


@dataclass
class Counters:
    phase: str = "collect"
    env_steps: int = 0  # chunked env steps, all phases
    primitive_steps: int = 0
    episodes: int = 0
    demo_warmup_step: int = 0
    warmup_step: int = 0
    online_env_steps: int = 0
    next_eval: int = 0
    next_checkpoint: int = 0
    critic_updates_owed: float = 0.0  # fractional updates per step carry over between episodes
    actor_updates_owed: float = 0.0
    wall_seconds: float = 0.0  # training wall-clock up to the last checkpoint, summed over resumed invocations


class Stage2Run:
    """One Stage II run of MiDAS in ``run_dir`` (created, or resumed if it holds a state)."""

    def __init__(self, base_policy, task: str, reset: Any, demos: list[Episode], config: Config,
                 run_dir: str | Path, seed: int, quiet: bool = False, provenance: dict[str, Any] | None = None,
                 tensorboard: bool = False):
        self.config, self.seed, self.quiet = config, seed, quiet
        self.provenance = provenance or capture()  # this invocation's: the commit and load behind what it writes
        self.run_dir = Path(run_dir)
        self.base = FrozenBase(base_policy, proprio_state(config))
        self.chunk_shape = check_chunk_shape(base_policy, config)
        self.base_sha256 = base_fingerprint(base_policy)  # what policy/ will name as its base
        self.env = make_env(task, reset, config.env, seed=seed)
        self.task, self.reset = self.env.task_name, reset
        torch.manual_seed(seed)
        self.rng = np.random.default_rng(seed)
        self.agent = make_agent(config, base_policy.embed_dim, self.chunk_shape)
        learner_state_dim = base_policy.embed_dim + proprio_dim(config)
        self.replay = SuccessBalancedReplay(stage2_spec(self.env.spec.state_dim, learner_state_dim, self.chunk_shape),
                                            config.replay)
        self.counters = Counters(next_eval=0, next_checkpoint=config.stage2.checkpoint_every)
        self.log = RunLog(self.run_dir, lambda: {
            "env_steps": self.counters.env_steps, "online_env_steps": self.counters.online_env_steps,
            "primitive_steps": self.counters.primitive_steps, "episode": self.counters.episodes}, tensorboard)
        self.pending: dict[str, Any] | None = None  # the online episode whose updates are under way
        recover_directory(self.run_dir / "state")  # what a kill between two renames of a checkpoint left
        if (self.run_dir / "state" / "state.json").exists():
            self._load()
            if self.counters.phase == "done" and self.counters.online_env_steps < config.stage2.online_env_steps:
                self._reopen()
            record_resume(self.run_dir / "config.json", self.provenance)
        else:  # a new run, or one interrupted before its first checkpoint: it starts over, and so does its log
            self._start(demos)
        self.log.start_clock(self.counters.wall_seconds)  # on top of the checkpoint's seconds when resumed

    def _start(self, demos: list[Episode]) -> None:
        """A new run: an empty log, the demonstrations in the replay as the agent wants them, and ``config.json``."""
        self.log.cut(0)
        for episode in demos:
            if not episode.success or episode.task != self.task:
                raise MidasError(f"A demonstration ({episode.task}, seed {episode.seed}) is not a success of"
                                 f" {self.task}: expected successful demos of the task.")
            if not self.agent.uses_demos:
                continue
            transitions = with_features(episode_to_chunks(episode, self.config.env, self.agent.demo_chunk_stride),
                                        self.base, self.env.instruction)
            if self.agent.demos_in_main:
                self.replay.main.add(transitions)
            self.replay.success.add(transitions)
        atomic_write_json(self.run_dir / "config.json", {"task": self.task, "seed": self.seed,
                                                        "reset": self.reset.describe(), "demos": len(demos),
                                                        "config": self.config.to_dict(),
                                                        "provenance": self.provenance})

    # -- data ----------------------------------------------------------------------------------------------------------
    def _batch(self, source: str = "mixed") -> dict[str, torch.Tensor]:
        """A batch for an update: success-balanced (or as the agent mixes it), or from B_succ alone."""
        size = self.config.replay.batch_size
        if source == "success":
            batch = self.replay.success.sample(size, self.rng)
            batch["from_success"] = np.ones(size, dtype=np.float32)
        else:
            batch = self.replay.sample(size, self.rng, self.agent.success_ratio(self.counters.online_env_steps))
        tensors = {k: torch.from_numpy(np.asarray(v, dtype=np.float32)) for k, v in batch.items()}
        if self.config.stage2.fresh_base_samples:  # a new draw from pi_base^K at s and s' (Algorithm 1, lines 6, 19)
            _, tensors["base_chunk"] = self.base.features(batch["state"], self.env.instruction)
            _, tensors["next_base_chunk"] = self.base.features(batch["next_state"], self.env.instruction)
        return tensors

    def run_episode(self, use_actor: bool) -> dict[str, Any]:
        """One training episode (pi_base^K alone while collecting, the agent on it online); adds it to the replay."""
        obs, _ = self.env.reset(seed=episode_seed(self.seed, self.counters.episodes))
        rows: list[dict[str, Any]] = []
        done, success = False, False
        while not done:
            base_noise = torch.randn(1, *self.chunk_shape)
            embedding, base_chunk = self.base.features(obs["state"][None], obs["instruction"], base_noise)
            if use_actor:
                if proposal_std := self.config.stage2.base_proposal_noise_std:  # a stochastic base proposal
                    base_chunk = (base_chunk + proposal_std * torch.randn_like(base_chunk)).clamp(-1.0, 1.0)
                state = obs["state"][None]
                chunks, noises = self.agent.act(
                    embedding, base_chunk, base_noise,
                    lambda n, s=state, i=obs["instruction"]: self.base.chunk(s, i, n))
                chunk, noise = chunks[0], noises[0]
            else:  # pi_base^K, optionally with exploration noise so that B_warm holds other chunks at similar states
                chunk, noise = base_chunk[0], base_noise[0]
                if noise_std := self.config.stage2.collect_noise_std:
                    noise = torch.from_numpy(self.rng.normal(0.0, noise_std, chunk.shape)).float()
                    chunk = (chunk + noise).clamp(-1.0, 1.0)
            next_obs, reward, terminated, truncated, info = self.env.step_chunk(chunk.numpy())
            rows.append({"state": obs["state"], "chunk": info["step_actions"], "reward": reward,
                         "next_state": next_obs["state"], "terminal": float(terminated), "steps": info["steps"],
                         "discount": info["discount"], "embedding": embedding[0].numpy(),
                         "base_chunk": base_chunk[0].numpy(), "noise": noise.numpy()})
            obs, done, success = next_obs, terminated or truncated, terminated
        transitions = self._stack(rows, obs)
        self.replay.add_episode(transitions, success and self.agent.grow_success_buffer)
        self.counters.episodes += 1
        self.counters.env_steps += len(rows)
        self.counters.primitive_steps += self.env.steps
        return {"success": success, "chunks": len(rows), "length": self.env.steps}

    def _stack(self, rows: list[dict[str, Any]], last_obs: dict[str, Any]) -> dict[str, np.ndarray]:
        c = self.chunk_shape[0]
        for row in rows:  # a chunk cut short by success or the limit: pad its unexecuted tail with the last action
            actions = row["chunk"]
            row["chunk"] = np.concatenate([actions, np.repeat(actions[-1:], c - len(actions), axis=0)])
        out = {k: np.stack([np.asarray(r[k]) for r in rows]).astype(np.int32 if k == "steps" else np.float32)
               for k in rows[0]}
        next_emb, next_chunk = self.base.features(out["next_state"], last_obs["instruction"])
        out["next_embedding"], out["next_base_chunk"] = next_emb.numpy(), next_chunk.numpy()
        out["mc_return"] = returns_to_go(out["reward"], out["discount"])
        return out

    # -- the loop ------------------------------------------------------------------------------------------------------
    def train(self) -> dict[str, Any]:
        """Run the phases from where the run stands, then write ``policy/``, the curve and the final evaluation."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if self.counters.phase == "collect":
            self.collect()
        if self.counters.phase == "warmup":
            self.warmup()
        if self.counters.phase == "online":
            self.online()
        try:
            self.save_policy()
            self.plot()
            return self.final_evaluation()
        except stop.Interrupted as error:  # during the final evaluation: the run resumes at "done" and makes it again
            raise error.at(self.run_dir / "state") from None

    def collect(self) -> None:
        """The demo warmup (first, if the schedule has one), then pi_base^K episodes until B_warm holds the
        schedule's collect chunks (Algorithm 1, lines 3-4)."""
        plan = self.agent.schedule
        if self.counters.env_steps == 0:
            self._warmup("demo-warmup", plan.demo_warmup_passes * len(self.replay.success), plan.warmup_updates,
                         "success", "success", "demo warmup")
        with tqdm(total=plan.collect_env_steps, initial=min(self.counters.env_steps, plan.collect_env_steps),
                  desc="collect B_warm", unit="chunk", disable=self.quiet) as bar:
            while self.counters.env_steps < plan.collect_env_steps:
                before = self.counters.env_steps
                result = self.run_episode(use_actor=False)
                self.log.log({"phase": "collect", **result})
                bar.update(self.counters.env_steps - before)
                self._stop_point()
        self._next_phase("warmup")

    def warmup(self) -> None:
        """W offline steps of critic TD and actor warmup updates on B_warm (Algorithm 1, lines 5-10)."""
        plan = self.agent.schedule
        self._warmup("warmup", plan.warmup_steps, plan.warmup_updates, "mixed", self.agent.warmup_actor_source,
                     "offline warmup")
        self._next_phase("online")

    def online(self) -> None:
        """Episodes of the agent on pi_base^K, each followed by its updates, with curve evaluations every
        ``eval_every`` chunks and at the end (Algorithm 1, lines 11-24)."""
        c = self.config.stage2
        with tqdm(total=c.online_env_steps, initial=self.counters.online_env_steps, desc="online RL", unit="chunk",
                  disable=self.quiet) as bar:
            # an episode whose updates a stop interrupted (``pending``, from the checkpoint) finishes them first
            while self.pending is not None or self.counters.online_env_steps < c.online_env_steps:
                if self.pending is None:
                    if self.counters.online_env_steps >= self.counters.next_eval:
                        self._curve_evaluation()
                        self.counters.next_eval += c.eval_every
                    result = self.run_episode(use_actor=True)
                    self.counters.online_env_steps += result["chunks"]
                    self.pending = {"result": result, "metrics": {}, "chunks_done": 0}
                    bar.update(result["chunks"])
                self.updates()
                result, metrics, self.pending = self.pending["result"], self.pending["metrics"], None
                self.log.log({"phase": "online", **result, **metrics})
                bar.set_postfix(success=result["success"])
                if self.counters.online_env_steps >= self.counters.next_checkpoint:
                    self.counters.next_checkpoint += c.checkpoint_every
                    self._save()
                self._stop_point()
        self._curve_evaluation()
        self._next_phase("done")

    def updates(self) -> dict[str, float]:
        """The N x k updates after the online episode of N chunks in ``pending``, interleaved per chunk (Algorithm 1,
        lines 15-22), with a safe point after each chunk's share; the actor's wait for ``actor_start_env_steps``
        online chunks. Returns the last update's metrics (also kept in ``pending``)."""
        plan, pending = self.agent.schedule, self.pending
        actor_on = self.counters.online_env_steps >= plan.actor_start_env_steps
        while pending["chunks_done"] < pending["result"]["chunks"]:
            for _ in range(self._owed("critic_updates_owed", plan.critic_updates_per_step)):
                pending["metrics"].update(self.agent.critic_update(self._batch()))
            for _ in range(self._owed("actor_updates_owed", plan.actor_updates_per_step * actor_on)):
                pending["metrics"].update(self.agent.actor_update(self._batch()))
            pending["chunks_done"] += 1
            self._stop_point()
        return pending["metrics"]

    def _stop_point(self) -> None:
        """A safe point: if SIGINT or SIGTERM asked for a stop (``midas.stop``), checkpoint here and stop."""
        if stop.requested() is not None:
            self._save()
            raise stop.Interrupted(stop.requested(), self.run_dir / "state")

    def _curve_evaluation(self) -> None:
        """A point of the learning curve. A stop asked for during it is taken just before it: the generators are put
        back, the state is saved as it was then, and the evaluation is made again on resume."""
        generators = torch.get_rng_state(), self.rng.bit_generator.state
        try:
            self._evaluate(self.config.stage2.curve_eval_episodes)
        except stop.Interrupted as error:
            torch.set_rng_state(generators[0])
            self.rng.bit_generator.state = generators[1]
            self._save()
            raise error.at(self.run_dir / "state") from None

    def _next_phase(self, phase: str) -> None:
        self.counters.phase = phase
        self._save()

    def _warmup(self, phase: str, total: int, updates: int, critic_source: str, actor_source: str,
                desc: str) -> None:
        """``total`` steps of ``updates`` critic TD and actor warmup updates, counted in ``Counters.<phase>_step``
        (resumable: logged and checkpointed every 500 steps and at the end). The demo warmup (the release's, before
        any rollout) runs ``demo_warmup_passes`` x (demo transitions) steps of it on B_succ, which holds the
        demonstrations alone then."""
        counter = f"{phase.replace('-', '_')}_step"
        critic, actor = {}, {}
        with tqdm(total=total, initial=getattr(self.counters, counter), desc=desc, unit="step",
                  disable=self.quiet or not total) as bar:
            while (step := getattr(self.counters, counter)) < total:
                for _ in range(updates):
                    critic = self.agent.critic_update(self._batch(critic_source))
                    actor = self.agent.warmup_actor_update(self._batch(actor_source))
                setattr(self.counters, counter, step + 1)
                bar.update(1)
                if (step + 1) % 500 == 0 or step + 1 == total:
                    self.log.log({"phase": phase, counter: step + 1, **critic, **actor})
                    self._save()
                self._stop_point()

    def _owed(self, name: str, per_step: float) -> int:
        """Whole updates due for one chunk at ``per_step`` updates per chunk; the fraction carries over."""
        owed = getattr(self.counters, name) + per_step
        due = int(owed + 1e-9)
        setattr(self.counters, name, owed - due)
        return due

    def wall_seconds(self) -> float:
        """Seconds of collection, warmup, online RL and curve evaluations so far (``runs.RunLog``)."""
        return self.log.seconds()

    def policy(self, deterministic: bool = True) -> AdaptedPolicy:
        return AdaptedPolicy(self.base, self.agent, deterministic)

    def save_policy(self) -> None:
        """Write ``policy/``, the finished run as a policy (``midas eval --policy RUN_DIR``; ``stage2_policy``)."""
        save_stage2_policy(self.run_dir / "policy", self.agent, self.config, self.base.policy, self.base_sha256,
                           {"tasks": [self.task], "seed": self.seed,
                            "online_env_steps": self.counters.online_env_steps, "provenance": finish(self.provenance)})

    def _evaluate(self, episodes: int) -> dict[str, Any]:
        result = evaluate(self.policy(), self.task, episodes, self.reset, seed=EVAL_SEED_OFFSET + self.seed,
                          env_config=self.config.env, quiet=True)
        self.log.log({"phase": "eval", "success_rate": result.success_rate, "ci95": result.ci95,
                      "mean_length": result.mean_length})
        return result.to_dict()

    def final_evaluation(self) -> dict[str, Any]:
        path = self.run_dir / "final_eval.json"
        if not path.exists():
            result = evaluate(self.policy(), self.task, self.config.stage2.eval_episodes, self.reset,
                              seed=EVAL_SEED_OFFSET + self.seed, env_config=self.config.env, quiet=self.quiet)
            atomic_write_json(path, result.to_dict() | {"provenance": finish(self.provenance)})
        return json.loads(path.read_text())

    # -- persistence ---------------------------------------------------------------------------------------------------
    def _save(self) -> None:
        committed = self.log.commit()
        self.counters.wall_seconds = committed["wall_seconds"]
        tensors = self.agent.tensors()
        meta: dict[str, Any] = {"counters": self.counters.__dict__, "numpy_rng": self.rng.bit_generator.state,
                                "optimizers": {}, "metrics_lines": committed["metrics_lines"]}
        if self.pending is not None:  # as [key, value] pairs: the logged row keeps its keys' order
            meta["pending"] = {"result": list(self.pending["result"].items()),
                               "metrics": list(self.pending["metrics"].items()),
                               "chunks_done": self.pending["chunks_done"]}
        for name, optimizer in self.agent.optimizers().items():
            opt_tensors, meta["optimizers"][name] = optimizer_state(optimizer, name)
            tensors.update(opt_tensors)
        tensors["rng.torch"] = torch.get_rng_state()
        with atomic_directory(self.run_dir / "state", overwrite=True) as tmp:
            save_file({k: v.detach().contiguous() for k, v in tensors.items()}, str(tmp / AGENT_FILE))
            self.replay.save(tmp / "replay")
            atomic_write_json(tmp / "state.json", seal(tmp, meta))  # last: the SHA-256 of every file above

    def _load(self) -> None:
        folder = self.run_dir / "state"
        meta = read_state_json(folder, "midas rl")  # checked against its seal, as are the files it records
        tensors = read_tensors(folder / AGENT_FILE, "midas rl")
        try:
            self.agent.load_tensors(tensors)
            for name, optimizer in self.agent.optimizers().items():
                load_optimizer_state(optimizer, name, tensors, meta["optimizers"][name])
            torch.set_rng_state(tensors["rng.torch"])
            self.rng.bit_generator.state = meta["numpy_rng"]
            self.counters = Counters(**meta["counters"])
            pending = meta.get("pending")
            self.pending = None if pending is None else {
                "result": dict(pending["result"]), "metrics": dict(pending["metrics"]),
                "chunks_done": int(pending["chunks_done"])}
            lines = int(meta["metrics_lines"])
        except (KeyError, TypeError, ValueError, RuntimeError, IndexError, AttributeError, OverflowError) as error:
            why = reason(error)
            raise MidasError(f"The run state in {str(folder)!r} does not fit this run ({why}): expected a state"
                             " written by midas rl with the run's config.") from None
        self.replay.load(folder / "replay")
        self.log.cut(lines)  # drop what was logged after the checkpoint

    def _reopen(self) -> None:
        """Continue a finished run to a larger ``stage2.online_env_steps``, as if it had been started with it.

        The finished run's last curve evaluation stands in for the one an uninterrupted run makes at the same point;
        its final evaluation is kept as ``final_eval_<online chunks>.json`` and the new one is written at the new end.
        """
        done_at = self.counters.online_env_steps
        if done_at >= self.counters.next_eval:
            self.counters.next_eval += self.config.stage2.eval_every
        self.counters.phase = "online"
        previous = self.run_dir / "final_eval.json"
        if previous.exists():
            previous.replace(self.run_dir / f"final_eval_{done_at}.json")
        saved = json.loads((self.run_dir / "config.json").read_text())
        atomic_write_json(self.run_dir / "config.json", saved | {"config": self.config.to_dict()})

    def plot(self) -> None:
        name = {"midas": "MiDAS Stage II", "dice-rl": "DICE-RL", "dsrl": "DSRL"}.get(self.config.stage2.algorithm)
        plot_learning_curve(self.run_dir, f"{name} on {self.task}")

