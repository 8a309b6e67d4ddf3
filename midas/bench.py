"""``midas bench``: a resumable grid of (task, method, seed) runs under one protocol, aggregated into side-by-side tables.

Per (task, seed) every method shares the same K scripted demonstrations and the same pi_base^K (Stage I), so the
columns differ only in the method. Each step is a ``midas`` command, run in a process of its own as a typed
:class:`midas.commands.Call` (``python -m midas.worker``) on a backend (:mod:`midas.backends`: this machine, or a Ray
cluster), with its log beside its output; the logs and records show each call's equivalent command line::

    RUNS/TASK/sSEED/demos              midas demos --num K --seed SEED
    RUNS/TASK/sSEED/stage1             midas bc (pi_base^K)
    RUNS/TASK/sSEED/METHOD.eval.json   zero-shot and bc: midas eval (50 episodes, seed 1000 + SEED)
    RUNS/TASK/sSEED/METHOD/            RL methods: midas rl run folder (final_eval.json, metrics.jsonl);
                                       filtered-bc: midas filtered-bc run folder (the same two files)

A finished step is skipped and an interrupted RL run continues with ``--resume``, so running the same bench again
completes it; a run folder made with other settings than the bench asks for (``run_conflicts``), or an evaluation of
another size, seed or reset (``eval_conflicts``), refuses the grid before anything runs, rather than lending its
numbers to another command. Each midas command locks its own run folder (``midas.locks``); the bench locks its results
folder for its whole run and a (task, seed) folder while it makes the shared demos and Stage I there, waiting for
another bench over the same runs folder that is making them. ``aggregate`` writes ``table.md`` (rows tasks and their
average, columns methods, mean +- std over seeds, best in bold; paired comparisons of the methods; where the records
came from), ``curves/TASK.png`` (success against env steps, mean line, std band and thin per-seed lines per method),
``results.json`` and ``runs/*.json`` (one per run: its final evaluation, curve, commands, minutes, resolved config,
evaluation seed, source and the provenance its midas command recorded when it ran: commit, times, machine load).
"""

from __future__ import annotations

import itertools
import json
import os
import platform
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from midas.backends import LocalBackend, RayBackend, Step, run_midas  # noqa: F401 (run_midas: benchmarks/ use it)
from midas.commands import Call
from midas.errors import MidasError
from midas.evaluation import EVAL_SEED_OFFSET
from midas.io import atomic_write_json, atomic_write_text, ensure_writable_dir
from midas.locks import run_lock
from midas.stats import (BOOTSTRAP_RESAMPLES, EXACT_MAX_PAIRS, MIN_PAIRS_FOR_INTERVAL, PERMUTATION_RESAMPLES,
                         STATS_SEED, compare)


@dataclass(frozen=True)
class Method:
    """One column of the table: an evaluation of a fixed policy, or a Stage II run with config overrides."""

    description: str
    kind: str  # "eval" (no training), "rl" (a midas rl run) or "filtered-bc" (a midas filtered-bc run)
    policy: str = "stage1"  # "stage1" (pi_base^K) or "generalist" (the base checkpoint, no Stage I)
    overrides: tuple[str, ...] = field(default=())


# The Stage II choices where the paper's text and the authors' release differ, set to the text's reading.
PAPER_TEXT_READING = ("stage2.critic_layer_norm=false", "stage2.parl_base_candidate=false",
                      "stage2.distillation_target=elites", "stage2.learn_std=false", "stage2.online_action=sample",
                      "stage2.exploration_std=0", "stage2.warmup_actor_target=base", "stage2.demo_warmup_passes=0")

METHODS: dict[str, Method] = {
    "zero-shot": Method("the pretrained generalist, no demonstration", "eval", policy="generalist"),
    "bc": Method("Stage I alone (pi_base^K)", "eval"),
    "midas": Method("MiDAS: Stage I, then residual RL with warmup, success balancing and PA-RL", "rl"),
    "midas-no-exploration": Method("option: MiDAS without exploration noise on the online chunks (the release's"
                                   " acting: the actor's mean alone)", "rl", overrides=("stage2.exploration_std=0",)),
    "midas-paper-text": Method("option: the paper's text read literally (no LayerNorm, no base candidate, all M"
                               " elites distilled, the mean regressed, sampled online actions, no noise, the warmup"
                               " fits a_base on every state, no demo warmup)", "rl", overrides=PAPER_TEXT_READING),
    "midas-warmup-base": Method("option: MiDAS with the text's warmup (the actor fits a_base on every state, demos"
                                " too; no demo warmup)", "rl",
                                overrides=("stage2.warmup_actor_target=base", "stage2.demo_warmup_passes=0")),
    "midas-no-stage1": Method("ablation: Stage II from the zero-shot generalist", "rl", policy="generalist"),
    "midas-no-success-buffer": Method("ablation: uniform replay batches (rho_succ = 0)", "rl",
                                      overrides=("replay.success_ratio=0",)),
    "midas-no-base-action": Method("ablation: the actor does not see the base chunk", "rl",
                                   overrides=("stage2.use_base_action=false",)),
    "midas-persistent-bc": Method("ablation: a success-only BC penalty on every PA-RL update (weight 1)", "rl",
                                  overrides=("stage2.success_bc_weight=1.0",)),
    "midas-additive": Method("ablation: a bounded additive residual, clip(a_base + 0.5 tanh(u))", "rl",
                             overrides=("stage2.residual_scale=0.5",)),
    "midas-trust-region": Method("option: PA-RL trust region of 0.2 around the base chunk (the real-world table)",
                                 "rl", overrides=("stage2.trust_region=0.2",)),
    "midas-trust-region-all": Method("option: the trust region of 0.2 on every action value, the gripper too", "rl",
                                     overrides=("stage2.trust_region=0.2", "stage2.trust_region_gripper_free=false")),
    "dice-rl": Method("baseline: DICE-RL, additive residual with a filtered zero-residual penalty", "rl",
                      overrides=("stage2.algorithm=dice-rl",)),
    "dice-rl-held-noise": Method("option: DICE-RL with MiDAS's cpu exploration, noise of std 0.1 held over each"
                                 " chunk on top of its residual's sample", "rl",
                                 overrides=("stage2.algorithm=dice-rl", "dice_rl.exploration_std=0.1",
                                            "dice_rl.exploration_noise=chunk")),
    "dice-rl-parl": Method("diagnostic: DICE-RL's critics, data and residual with MiDAS's PA-RL extraction (neither"
                           " paper's method)", "rl",
                           overrides=("stage2.algorithm=dice-rl", "dice_rl.policy_extraction=parl")),
    "dsrl": Method("baseline: DSRL, SAC in pi_base^K's initial-noise space", "rl", overrides=("stage2.algorithm=dsrl",)),
    "filtered-bc": Method("baseline: rounds of rollouts, successes kept cumulatively, Stage I retrained on them",
                          "filtered-bc"),
}


# -- grids: a method with config values of its own --------------------------------------------------------------------
GRID_MARK = "@"  # METHOD@SECTION.FIELD=VALUE,...: the method with those values too (a column and run folder name)
SHARED_SECTIONS = ("stage1", "pretrain")  # made once per (task, seed), not per method: a grid over them changes nothing


def split_values(text: str) -> list[str]:
    """``text`` cut at its commas outside brackets: ``10,[16,16]`` is ``10`` and ``[16,16]``."""
    parts, depth, current = [], 0, ""
    for char in text:
        depth += {"[": 1, "]": -1}.get(char, 0)
        if char == "," and depth == 0:
            parts.append(current)
            current = ""
        else:
            current += char
    return [part for part in [*parts, current] if part]


def split_methods(text: str) -> list[str]:
    """``--methods`` as names: cut at its commas, where a KEY=VALUE piece continues the grid point before it
    (``bc,midas@stage2.a=1,stage2.b=2`` is bc and one grid point of midas)."""
    names: list[str] = []
    for piece in split_values(text):
        if "=" in piece and GRID_MARK not in piece and names and GRID_MARK in names[-1]:
            names[-1] += "," + piece
        else:
            names.append(piece)
    return names


def method_spec(name: str) -> Method:
    """The Method a column stands for: one of METHODS by name, or a grid point ``METHOD@KEY=VALUE,...`` (an rl or
    filtered-bc method with those config values added to its own)."""
    base, _, point = name.partition(GRID_MARK)
    if base not in METHODS:
        raise MidasError(f"Unknown method {base!r}: expected one of {', '.join(METHODS)}.")
    spec = METHODS[base]
    if not point:
        return spec
    if spec.kind == "eval":
        raise MidasError(f"Method {name!r} gives config values to {base}, an evaluation of a shared policy: expected"
                         " an rl or filtered-bc method.")
    if "/" in point:
        raise MidasError(f"Method {name!r} holds a '/': expected values that can name a run folder.")
    sets = tuple(split_values(point))
    return Method(f"{spec.description}; with {', '.join(sets)}", spec.kind, spec.policy, (*spec.overrides, *sets))


def expand_grid(methods: list[str], grid: list[str]) -> list[str]:
    """Every rl or filtered-bc method once per point of ``grid`` (``SECTION.FIELD=V1,V2,...`` entries; every
    combination, in the order given), each a method of its own name (``midas@stage2.parl_steps=10``); evaluations
    (zero-shot, bc) once, since they do not depend on the grid's values."""
    if not grid:
        return methods
    axes, keys = [], set()
    for entry in grid:
        key, equals, values = entry.partition("=")
        if not equals or "." not in key or not split_values(values):
            raise MidasError(f"--grid {entry!r} is not SECTION.FIELD=V1,V2,...: expected e.g."
                             " --grid stage2.parl_steps=10,30.")
        if key.split(".")[0] in SHARED_SECTIONS:
            raise MidasError(f"--grid {entry!r} varies {key}, which every method of a (task, seed) shares: expected"
                             " values of the methods' own runs (stage2, replay, dice_rl, dsrl, filtered_bc, env).")
        if key in keys:
            raise MidasError(f"--grid names {key} twice: expected one --grid per field, with all its values.")
        keys.add(key)
        axes.append([f"{key}={value}" for value in split_values(values)])
    points = [",".join(point) for point in itertools.product(*axes)]
    expanded = []
    for name in methods:
        if method_spec(name).kind == "eval":
            expanded.append(name)
        else:
            mark = "," if GRID_MARK in name else GRID_MARK
            expanded += [f"{name}{mark}{point}" for point in points]
    if expanded == methods:
        raise MidasError("--grid varies the runs of rl and filtered-bc methods: expected one of them in --methods.")
    return expanded


@dataclass
class BenchConfig:
    tasks: list[str]
    methods: list[str]
    seeds: list[int]
    out: Path
    runs: Path
    num_demos: int = 1
    reset: str = "full"
    preset: str = "cpu"
    overrides: list[str] = field(default_factory=list)
    base: str | None = None
    episodes: int = 50
    workers: int = 2
    tensorboard: bool = False  # the runs also write TensorBoard scalars (midas.runs)


def validate(config: BenchConfig) -> BenchConfig:
    """Resolve names and check every input before anything is written."""
    from midas.config import apply_overrides, get_preset
    from midas.envs.registry import env_spec, find_task, resolve_tasks, with_task_family
    from midas.inputs import base_or_default, check_fits
    from midas.policies.folders import policy_meta

    specs = {name: method_spec(name) for name in config.methods}
    if not config.methods or not config.seeds:
        raise MidasError("--methods and --seeds must not be empty: expected at least one of each.")
    config.tasks = resolve_tasks(",".join(config.tasks))
    for name in config.methods:
        apply_overrides(get_preset(config.preset), [*config.overrides, *specs[name].overrides])
    env = apply_overrides(get_preset(config.preset), config.overrides).env
    for task in config.tasks:
        find_task(task)[0].parse_reset(config.reset, task)
        # every method sits on the base (with no --base, the task's family's shipped one): refuse a misfit now
        base = policy_meta(base_or_default(config.base, task)).get("config")
        if isinstance(base, dict):
            check_fits(f"--base {config.base or 'the shipped generalist'}", base.get("state_dim"),
                       (base.get("chunk_size"), base.get("action_dim")), task, env_spec(with_task_family(env, task)))
    if config.num_demos < 1 or config.workers < 1 or config.episodes < 1:
        raise MidasError("--num-demos, --workers and --episodes must be positive integers.")
    ensure_writable_dir(config.out)
    ensure_writable_dir(config.runs)
    return config


class Bench:
    """The grid of ``config``; each of its steps runs on ``backend`` (default: worker processes on this machine)."""

    def __init__(self, config: BenchConfig, quiet: bool = False, backend: LocalBackend | RayBackend | None = None):
        self.config, self.quiet = validate(config), quiet
        self.backend = backend or LocalBackend(config.workers)
        self.cwd = os.getcwd()  # where the steps' relative paths point, on every node (run folders are shared)

    # -- one run -------------------------------------------------------------------------------------------------------
    def folder(self, task: str, seed: int) -> Path:
        return self.config.runs / task / f"s{seed}"

    def step(self, call: Call, log: Path, done: Path, resume: Call | None = None) -> None:
        """Run ``call`` on the backend unless ``done`` exists (or its ``resume`` where its run folder was started)."""
        self.backend.execute(Step(call, str(log), str(done), self.cwd, resume))

    def _prerequisite_calls(self, task: str, seed: int) -> list[Call]:
        """The calls that make the demos and pi_base^K of (task, seed)."""
        c, folder = self.config, self.folder(task, seed)
        demos = Call("demos", task=task, num=c.num_demos, seed=seed, reset=c.reset, out=str(folder / "demos"),
                     overwrite=True, quiet=True)
        stage1 = Call("bc", task=task, demos=str(folder / "demos"), out=str(folder / "stage1"), seed=seed,
                      preset=c.preset, quiet=True, base=c.base, set=tuple(c.overrides), tensorboard=c.tensorboard)
        return [demos, stage1]

    def _prerequisites(self, task: str, seed: int) -> list[Call]:
        """Make the demos and pi_base^K of (task, seed) once, shared by every method: the (task, seed) folder's lock is
        waited for, so that a second worker, or a second bench over the same runs folder, finds them made."""
        folder = self.folder(task, seed)
        demos, stage1 = calls = self._prerequisite_calls(task, seed)
        with run_lock(folder, "bench", wait=True):  # held here, by the bench, wherever the steps run
            self.step(demos, folder / "demos.log", folder / "demos" / "meta" / "info.json")
            self.step(stage1, folder / "stage1.log", folder / "stage1" / "policy" / "config.json")
        return calls

    def result_path(self, task: str, method: str, seed: int) -> Path:
        folder = self.folder(task, seed)
        return folder / f"{method}.eval.json" if method_spec(method).kind == "eval" else folder / method / "final_eval.json"

    def needs_base(self, method: str) -> bool:
        spec = method_spec(method)
        return spec.policy == "stage1" or spec.kind == "rl"

    def method_call(self, task: str, method: str, seed: int) -> tuple[Call, Call | None]:
        """The call that makes (task, method, seed) from its prerequisites, and the call that resumes it (None for an
        evaluation)."""
        c, spec, folder = self.config, method_spec(method), self.folder(task, seed)
        policy = str(folder / "stage1") if spec.policy == "stage1" else c.base
        if spec.kind == "eval":
            return Call("eval", task=task, episodes=c.episodes, reset=c.reset, seed=EVAL_SEED_OFFSET + seed,
                        json=str(self.result_path(task, method, seed)), quiet=True, policy=policy), None
        run_dir, command = folder / method, "rl" if spec.kind == "rl" else "filtered-bc"
        sets = self.method_sets(method)
        return (Call(command, task=task, demos=str(folder / "demos"), reset=c.reset, seed=seed, preset=c.preset,
                     out=str(run_dir), quiet=True, base=policy, set=sets, tensorboard=c.tensorboard),
                Call(command, resume=str(run_dir), quiet=True, tensorboard=c.tensorboard))

    def method_sets(self, method: str) -> tuple[str, ...]:
        """The --set values of a method's run: the bench's, the method's own, and the final evaluation's size."""
        return (*self.config.overrides, *method_spec(method).overrides, f"stage2.eval_episodes={self.config.episodes}")

    def check_reusable(self, jobs: list[tuple[str, str, int]]) -> None:
        """Refuse, before anything runs, a grid whose runs folder already holds a run (finished, to be reused, or
        started, to be resumed) or a pi_base^K made with other settings than this bench asks for: reusing it would put
        one setting's numbers under another's command."""
        c, conflicts = self.config, []
        for task, seed in dict.fromkeys((task, seed) for task, _, seed in jobs):
            stage1 = self.folder(task, seed) / "stage1"
            conflicts += run_conflicts(stage1, c.preset, c.overrides, c.reset, sections=("env", "stage1"))
        for task, method, seed in jobs:
            if method_spec(method).kind == "eval":
                call = self.method_call(task, method, seed)[0]
                conflicts += eval_conflicts(self.result_path(task, method, seed), call)
            else:
                conflicts += run_conflicts(self.folder(task, seed) / method, c.preset, self.method_sets(method), c.reset)
        if conflicts:
            more = f" (and {len(conflicts) - 3} more)" if len(conflicts) > 3 else ""
            raise MidasError(f"The runs folder {str(c.runs)!r} holds runs made with other settings: "
                             + "; ".join(conflicts[:3]) + more + ". Expected the same settings: give this bench another"
                             " --runs folder or move those run folders aside (an RL run continues to a larger budget"
                             " with `midas rl --resume RUN --online-env-steps N`).")

    def run_one(self, task: str, method: str, seed: int) -> dict[str, Any]:
        """Make (task, method, seed) if it is not finished; return its record."""
        result = self.result_path(task, method, seed)
        calls = self._prerequisites(task, seed) if self.needs_base(method) else []
        call, resume = self.method_call(task, method, seed)
        self.step(call, self.folder(task, seed) / f"{method}.log", result, resume)
        return record(task, method, seed, result, [*calls, call])

    # -- the grid ------------------------------------------------------------------------------------------------------
    def jobs(self) -> list[tuple[str, str, int]]:
        """Seed by seed, so that an interrupted bench holds whole seeds; evaluations first within a seed."""
        order = sorted(self.config.methods, key=lambda m: method_spec(m).kind != "eval")
        return [(t, m, s) for s in self.config.seeds for t in self.config.tasks for m in order]

    def run(self) -> list[dict[str, Any]]:
        """Run every unfinished job; a run that fails does not stop the others, and after the table is written the
        failures are raised together."""
        from tqdm import tqdm

        jobs = self.jobs()
        self.check_reusable(jobs)
        done = [self.record_if_done(*job) for job in jobs]
        todo = [job for job, rec in zip(jobs, done) if rec is None]
        records = [rec for rec in done if rec is not None]
        failures: list[MidasError] = []

        def attempt(job: tuple[str, str, int]) -> dict[str, Any] | MidasError:
            try:
                return self.run_one(*job)
            except MidasError as error:
                return error

        started = time.time()
        if todo:  # a Ray backend connects (or starts its cluster) only when there is something to run
            self.backend.start()
        try:
            with ThreadPoolExecutor(self.backend.slots(len(todo))) as pool, tqdm(
                    total=len(jobs), initial=len(records), desc="bench", unit="run", disable=self.quiet) as bar:
                for outcome in pool.map(attempt, todo):
                    bar.update(1)
                    if isinstance(outcome, MidasError):
                        failures.append(outcome)
                        continue
                    records.append(outcome)
                    self.aggregate(records, time.time() - started)  # the tables stay current while the bench runs
        finally:
            self.backend.close()
        self.aggregate(records, time.time() - started)
        if len(failures) == 1:
            raise failures[0]
        if failures:
            raise MidasError(f"{len(failures)} of {len(todo)} runs failed, the others finished: "
                             + " ".join(str(error) for error in failures))
        return records

    def record_if_done(self, task: str, method: str, seed: int) -> dict[str, Any] | None:
        """The record of a run that an earlier invocation finished, with the commands that made it."""
        path = self.result_path(task, method, seed)
        if not path.exists():
            return None
        calls = self._prerequisite_calls(task, seed) if self.needs_base(method) else []
        return record(task, method, seed, path, [*calls, self.method_call(task, method, seed)[0]])

    def finished(self, merge: list[Path] = ()) -> list[dict[str, Any]]:
        """Records of the finished runs of the grid; a cell without a finished run folder is taken from the per-run
        JSON that this bench's results folder or one of ``merge`` (other benches' results folders) already holds."""
        records = []
        for job in self.jobs():
            rec = self.record_if_done(*job)
            if rec is None:
                task, method, seed = job
                saved = [(d, d / "runs" / f"{task}-{method}-s{seed}.json") for d in [self.config.out, *merge]]
                rec = next((with_source(read_record(p), d, own=d == self.config.out) for d, p in saved if p.exists()),
                           None)
            if rec is not None:
                records.append(rec)
        return records

    # -- aggregation ---------------------------------------------------------------------------------------------------
    def command_line(self) -> str:
        """The midas bench command that makes this grid (run folders as given)."""
        c = self.config
        seeds = ",".join(map(str, c.seeds)) + ("," if len(c.seeds) == 1 else "")
        return Call("bench", tasks=",".join(c.tasks), methods=",".join(c.methods), seeds=seeds, num_demos=c.num_demos,
                    reset=c.reset, preset=c.preset, episodes=c.episodes, out=str(c.out), runs=str(c.runs),
                    set=tuple(c.overrides), base=c.base, tensorboard=c.tensorboard).command_line()

    def aggregate(self, records: list[dict[str, Any]], seconds: float | None = None) -> None:
        c = self.config
        out = c.out
        for rec in records:
            atomic_write_json(out / "runs" / f"{rec['task']}-{rec['method']}-s{rec['seed']}.json", rec)
        header = [f"`{self.command_line()}`", "",
                  f"Machine: {platform.machine()}, {os.cpu_count()} CPU cores, Python {platform.python_version()};"
                  f" {time.strftime('%Y-%m-%d')}. Preset {c.preset}, K = {c.num_demos}, resets {c.reset},"
                  f" {c.episodes} evaluation episodes, seeds {','.join(map(str, c.seeds))}."]
        if seconds is not None:
            header.append(f"Wall-clock of this invocation: {seconds / 60:.1f} min ({len(records)} runs finished).")
        paired, sources = paired_comparisons(records, c.methods), self.sources(records)
        body = [*table_lines(records, c.tasks, c.methods), *paired_lines(paired), *source_lines(sources, records)]
        atomic_write_text(out / "table.md", "\n".join([*header, "", *body]) + "\n")
        atomic_write_json(out / "results.json", {"config": {**c.__dict__, "out": str(c.out), "runs": str(c.runs)},
                                                 "runs": records, "paired": paired, "sources": sources})
        for task in c.tasks:
            plot_curves([r for r in records if r["task"] == task], task, out / "curves" / f"{task}.png")

    def sources(self, records: list[dict[str, Any]]) -> dict[str, int]:
        """Records per folder they were read from: this bench's run folders (counted together), its own results
        folder, or a --merge folder."""
        counts: dict[str, int] = {}
        for rec in records:
            source = rec.get("source") or "unknown"
            folder = str(self.config.runs) if Path(source).is_relative_to(self.config.runs) else source
            counts[folder] = counts.get(folder, 0) + 1
        return counts


def read_record(path: Path) -> dict[str, Any]:
    """A per-run JSON that ``aggregate`` wrote, checked for the fields a table needs."""
    try:
        rec = json.loads(path.read_text())
        fields = [("task", str), ("method", str), ("seed", int), ("success_rate", (int, float))]
        if not isinstance(rec, dict) or not all(isinstance(rec.get(k), t) for k, t in fields):
            raise ValueError("missing task, method, seed or success_rate")
    except ValueError as error:
        raise MidasError(f"{path} is not a per-run record of midas bench ({error}): expected the JSON that"
                         " `midas bench` writes under RESULTS/runs/.") from error
    return {"provenance": None, "config": None, "eval_seed": None} | rec  # records made before these were kept


EVAL_SETTINGS = ("policy", "task", "instruction", "reset", "seed", "episodes", "max_steps", "num_envs")


def record(task: str, method: str, seed: int, result: Path, calls: list[Call]) -> dict[str, Any]:
    """The per-run record of a finished run: its numbers, and what is needed to trust and redo them."""
    data = json.loads(result.read_text())
    rec = {"task": task, "method": method, "seed": seed, "success_rate": data["success_rate"],
           "episodes": data["episodes"], "ci95": data.get("ci95"), "mean_length": data.get("mean_length"),
           "commands": [call.command_line() for call in calls], "eval_seed": data.get("seed"),
           "provenance": data.get("provenance")}  # None: written before midas recorded it
    if method_spec(method).kind == "eval":
        rec["config"] = {k: data[k] for k in EVAL_SETTINGS if k in data}
        rec["source"] = str(result)
        if "seconds" in data:
            rec["wall_minutes"] = round(data["seconds"] / 60, 1)
        return rec
    run_dir = result.parent
    rec["config"], rec["source"] = run_config(run_dir), str(run_dir)
    if rec["provenance"] is not None and (run_dir / "config.json").exists():
        # the final evaluation's invocation may be a resume: keep the one that made the run folder and every resume
        saved = json.loads((run_dir / "config.json").read_text())
        rec["provenance"] |= {"run_started": saved.get("provenance"), "resumed": saved.get("resumed", [])}
    metrics = run_dir / "metrics.jsonl"
    if metrics.exists():
        rows = [json.loads(line) for line in metrics.read_text().splitlines() if line]
        rec["curve"] = [{"env_steps": r["env_steps"], "primitive_steps": r["primitive_steps"],
                         "success_rate": r["success_rate"]} for r in rows if r.get("phase") == "eval"]
        timed = [r["wall_s"] for r in rows if "wall_s" in r]  # runs from before wall_s was logged have none
        if timed:
            rec["wall_minutes"] = round((timed[-1] + data.get("seconds", 0.0)) / 60, 1)
    return rec


def flat_items(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested config dict as {"section.field": value}."""
    items: dict[str, Any] = {}
    for key, value in data.items():
        items.update(flat_items(value, f"{prefix}{key}.") if isinstance(value, dict) else {f"{prefix}{key}": value})
    return items


def run_conflicts(run_dir: Path, preset: str, sets: tuple[str, ...] | list[str], reset: str,
                  sections: tuple[str, ...] | None = None) -> list[str]:
    """How the run in ``run_dir`` differs from one made with these settings, as one "RUN has key=saved (this bench:
    asked), ..." phrase; [] where it does not, or where there is no run. The run's settings are the resolved config it
    saved (config.json, so that a preset default changed since the run counts), else its run.json's preset and --set
    values resolved with today's presets; either way the order of the --set values and values equal to a default do
    not count, nor do options the saved config predates. ``sections`` limits the comparison to the config sections
    the run depends on."""
    from midas.config import apply_overrides, get_preset

    path = run_dir / "run.json"
    if not path.exists():
        return []
    try:
        saved = json.loads(path.read_text())
        resolved = saved_config(run_dir)
        if resolved is None:
            resolved = as_json(apply_overrides(get_preset(saved.get("preset") or preset), list(saved.get("set") or ())))
        before = flat_items(resolved)
    except (OSError, json.JSONDecodeError, AttributeError, MidasError) as error:
        return [f"{path} cannot be compared ({error})"]
    asked = flat_items(as_json(apply_overrides(get_preset(preset), list(sets))))
    keys = [key for key in asked if (sections is None or key.split(".")[0] in sections) and key in before]
    differences = [f"{key}={json.dumps(before[key])} (this bench: {json.dumps(asked[key])})"
                   for key in keys if before[key] != asked[key]]
    if saved.get("reset") not in (None, reset):
        differences.append(f"--reset {saved['reset']} (this bench: {reset})")
    return [f"{run_dir} has " + ", ".join(differences)] if differences else []


def as_json(config: Any) -> dict[str, Any]:
    """A Config as its config.json holds it (tuples become lists), so that the two compare equal."""
    return json.loads(json.dumps(config.to_dict()))


def saved_config(run_dir: Path) -> dict[str, Any] | None:
    """The resolved config a run folder saved when it started (config.json's ``config``), None where it has none."""
    path = run_dir / "config.json"
    if not path.exists():
        return None
    config = json.loads(path.read_text()).get("config")
    if not isinstance(config, dict):
        raise MidasError(f"{path} holds no resolved config")
    return config


def eval_conflicts(result: Path, call: Call) -> list[str]:
    """How a finished evaluation's JSON differs from the one ``call`` (a midas eval Call) would write, in its task,
    episodes, seed and kind of reset, as one phrase; [] where it does not or where there is none."""
    if not result.exists():
        return []
    try:
        data = json.loads(result.read_text())
        saved = {key: data.get(key) for key in ("task", "episodes", "seed")} | {"reset": data["reset"]["kind"]}
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as error:
        return [f"{result} cannot be compared ({error})"]
    asked = {key: call.options[key] for key in ("task", "episodes", "seed")} | {
        "reset": call.options["reset"].split(":")[0]}
    differences = [f"{key}={json.dumps(saved[key])} (this bench: {json.dumps(asked[key])})"
                   for key in asked if saved[key] != asked[key]]
    return [f"{result} has " + ", ".join(differences)] if differences else []


def run_config(run_dir: Path) -> dict[str, Any] | None:
    """The resolved config a midas rl / filtered-bc run folder ran with (its config.json, provenance aside) and the
    arguments it was started with (run.json, under ``arguments``); None if the folder holds neither."""
    config, arguments = run_dir / "config.json", run_dir / "run.json"
    if not config.exists() and not arguments.exists():
        return None
    saved = json.loads(config.read_text()) if config.exists() else {}
    resolved = {k: v for k, v in saved.items() if k not in ("provenance", "resumed")}
    return resolved | ({"arguments": json.loads(arguments.read_text())} if arguments.exists() else {})


def table_lines(records: list[dict[str, Any]], tasks: list[str], methods: list[str]) -> list[str]:
    """Markdown shaped like the paper's Table 1: success % mean +- std over seeds, the best of each row in bold."""
    by: dict[tuple[str, str], list[float]] = {}
    for r in records:
        by.setdefault((r["task"], r["method"]), []).append(r["success_rate"])
    most = max((len(v) for v in by.values()), default=0)

    def cell(values: list[float]) -> tuple[float, str]:
        if not values:
            return -1.0, "-"
        mean, std = 100 * float(np.mean(values)), 100 * float(np.std(values))
        seeds = f" (n={len(values)})" if len(values) < most else ""  # a cell with fewer seeds than the others says so
        return mean, f"{mean:.1f} ± {std:.1f}{seeds}"
    lines = ["| task | " + " | ".join(methods) + " |", "|---" * (len(methods) + 1) + "|"]
    rows = [(t, {m: by.get((t, m), []) for m in methods}) for t in tasks]
    # the average row: per seed the mean over tasks, then mean +- std over the seeds that hold every task
    average: dict[str, list[float]] = {}
    for m in methods:
        per_seed: dict[int, list[float]] = {}
        for r in records:
            if r["method"] == m:
                per_seed.setdefault(r["seed"], []).append(r["success_rate"])
        average[m] = [float(np.mean(v)) for v in per_seed.values() if len(v) == len(tasks)]
    for name, values in [*rows, ("**average**", average)]:
        cells = [cell(values[m]) for m in methods]
        best = max(mean for mean, _ in cells)
        text = [f"**{s}**" if mean == best and mean >= 0 else s for mean, s in cells]
        lines.append(f"| {name} | " + " | ".join(text) + " |")
    lines += ["", f"± is the population standard deviation (np.std, ddof=0) over seeds of the cell's per-seed success."
                  f" The average row: per seed that has a run of all {len(tasks)} tasks, the mean over those"
                  f" {len(tasks)} tasks; then the mean ± the same std over those seeds."]
    if len({len(v) for v in by.values()}) > 1:
        lines += ["", f"Unequal numbers of seeds: cells average the seeds finished so far; (n=k) marks a cell of"
                      f" k < {most} seeds."]
    return lines + wall_clock_lines(records, tasks, methods)


def wall_clock_lines(records: list[dict[str, Any]], tasks: list[str], methods: list[str]) -> list[str]:
    """Minutes per run (training and final evaluation, as the run measured them), mean over the seeds that logged
    it; nothing if no run did."""
    timed = [r for r in records if "wall_minutes" in r]
    methods = [m for m in methods if any(r["method"] == m for r in timed)]
    if not methods:
        return []
    lines = ["", "Wall-clock per run, minutes (mean over the timed seeds, n); runs that shared the cores with"
             " another run are slower than a run alone.", "",
             "| task | " + " | ".join(methods) + " |", "|---" * (len(methods) + 1) + "|"]
    for task in tasks:
        cells = []
        for m in methods:
            values = [r["wall_minutes"] for r in timed if r["task"] == task and r["method"] == m]
            cells.append(f"{np.mean(values):.1f} (n={len(values)})" if values else "-")
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    return lines


def paired_comparisons(records: list[dict[str, Any]], methods: list[str]) -> list[dict[str, Any]]:
    """Every pair of the table's methods, A (the later column) - B (the earlier), over the (task, seed) cells where
    both have a record: success differences in percentage points (``midas.stats.compare``)."""
    success = {m: {(r["task"], r["seed"]): 100 * r["success_rate"] for r in records if r["method"] == m}
               for m in methods}
    rows = []
    for i, b in enumerate(methods):
        for a in methods[i + 1:]:
            result = compare(success[a], success[b])
            if result["n"]:
                rows.append({"a": a, "b": b, "unit": "percentage points of success", **result,
                             "cells": [list(cell) for cell in result["cells"]]})
    return rows


def paired_lines(paired: list[dict[str, Any]]) -> list[str]:
    """The paired comparisons as markdown, with how they were computed."""
    if not paired:
        return []
    lines = ["", "## Paired comparisons", "",
             "A − B in percentage points of success over the (task, seed) cells where both have a run (n pairs): the"
             f" mean difference, its 95 % percentile bootstrap interval ({BOOTSTRAP_RESAMPLES:,} resamples of the"
             f" pairs with replacement, numpy seed {STATS_SEED}) and a two-sided paired sign-flip permutation p-value"
             f" (exact over all 2^n sign patterns up to n = {EXACT_MAX_PAIRS}, else {PERMUTATION_RESAMPLES:,} sampled)."
             f" The interval needs {MIN_PAIRS_FOR_INTERVAL} pairs at least (below that no sign pattern reaches"
             " p < 0.05). A difference is marked significant where the interval excludes 0 and p < 0.05 (the"
             " percentile bootstrap of a few pairs runs narrow; the permutation test does not). The two runs of a pair share the"
             " demonstrations, pi_base^K and the evaluation seed.", "",
             "| A − B | n | mean | 95 % CI | p | |", "|---|---|---|---|---|---|"]
    for row in paired:
        ci = "-" if row["ci95"] is None else f"[{row['ci95'][0]:+.1f}, {row['ci95'][1]:+.1f}]"
        p = "-" if row["p_value"] is None else f"{row['p_value']:.3g}"
        mark = "**significant**" if row["significant"] else ""
        pair = f"{row['a']} − {row['b']}"
        lines.append(f"| {pair} | {row['n']} | {row['mean_difference']:+.1f} | {ci} | {p} | {mark} |")
    return lines


def with_source(rec: dict[str, Any], folder: Path, own: bool) -> dict[str, Any]:
    """A per-run record read from a results folder, its ``source`` that folder; a record that this bench's own folder
    holds keeps the source it was merged from, so that reporting again does not lose where it came from. An absolute
    folder is written relative to the working directory, so that committed tables name no machine's paths."""
    shown = os.path.relpath(folder) if folder.is_absolute() else str(folder)
    return rec | {"source": rec["source"] if own and rec.get("source") else shown}


def source_lines(sources: dict[str, int], records: list[dict[str, Any]]) -> list[str]:
    """Where the records came from (folders, and the code commits their runs recorded)."""
    if not records:
        return []
    lines = ["", "## Sources", "", "| records | read from |", "|---|---|"]
    lines += [f"| {n} | {folder} |" for folder, n in sources.items()]
    commits: dict[str, int] = {}
    for rec in records:
        prov = rec.get("provenance") or {}
        commit = prov.get("git_commit")
        name = ("without provenance (made before midas recorded it)" if not prov
                else "without a git commit (not run from a checkout)" if commit is None
                else f"at {commit[:12]}" + (" with uncommitted changes under midas/" if prov.get("git_dirty") else ""))
        commits[name] = commits.get(name, 0) + 1
    lines += ["", "Code of the runs (the commit each midas command recorded when it wrote its result): "
              + "; ".join(f"{n} {name}" for name, n in commits.items()) + "."]
    return lines


def plot_curves(records: list[dict[str, Any]], task: str, path: Path) -> None:
    """Success against env steps: per RL method the mean over seeds, a std band and each seed's curve thin;
    evaluation rows as lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not records:
        return
    fig, ax = plt.subplots(figsize=(6.5, 4))
    methods = sorted({r["method"] for r in records}, key=lambda m: (list(METHODS).index(m.partition(GRID_MARK)[0]), m))
    for i, method in enumerate(methods):
        runs = [r for r in records if r["method"] == method]
        color = f"C{i}"
        if method_spec(method).kind == "eval":
            ax.axhline(100 * np.mean([r["success_rate"] for r in runs]), color=color, ls="--", label=method)
            continue
        curves = [r.get("curve", []) for r in runs if r.get("curve")]
        if not curves:
            continue
        n = min(len(c) for c in curves)  # evaluation i of every seed sits at the same online step
        x = np.mean([[p["primitive_steps"] for p in c[:n]] for c in curves], axis=0)
        y = 100 * np.array([[p["success_rate"] for p in c[:n]] for c in curves])
        ax.plot(x, y.mean(0), color=color, marker="o", ms=3, label=f"{method} (n={len(curves)})")
        if len(curves) > 1:  # each seed too: single evaluations swing, and the band alone hides how
            for c in curves:
                ax.plot([p["primitive_steps"] for p in c], [100 * p["success_rate"] for p in c], color=color, lw=0.6,
                        alpha=0.35)
        ax.fill_between(x, y.mean(0) - y.std(0), y.mean(0) + y.std(0), color=color, alpha=0.2)
    ax.set_xlabel("environment steps (primitive, incl. warmup rollouts)")
    ax.set_ylabel("success %")
    ax.set_ylim(-2, 102)
    ax.set_title(task)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)
