"""The ``midas`` command line: envs, demos, inspect, pretrain, bc, eval, rl, adapt, filtered-bc, bench, config.

User mistakes raise :class:`midas.errors.MidasError`; ``main`` prints its one-sentence message and exits with status 2,
without a traceback.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import time
import warnings
from pathlib import Path

from midas.commands import (COMMANDS, AdaptArgs, BcArgs, BenchArgs, Command, ConfigArgs, DemosArgs, EnvsArgs,
                            EvalArgs, FilteredBcArgs, InspectArgs, PretrainArgs, RecordsProvenance, RlArgs, RunInputs)
from midas.errors import MidasError


def _quiet_third_party() -> None:
    # gymnasium warns about Meta-World's env registration on import; nothing a user can act on.
    warnings.filterwarnings("ignore", module="gymnasium")
    warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high")
    os.environ.setdefault("MUJOCO_GL", "egl")


# -- midas envs ---------------------------------------------------------------------------------------------------------
def cmd_envs(args: EnvsArgs) -> int:
    from midas.envs.registry import FAMILIES, find_task, resolve_tasks

    names = resolve_tasks(args.split) if args.split else [t for family in FAMILIES.values() for t in family.tasks]
    tasks = {n: find_task(n) for n in names}  # name -> (family, task)
    families = [family for family in FAMILIES.values() if any(tasks[n][0] is family for n in names)]
    # a split holding every task of its family (MT50) says nothing about a task
    splits = {s: members for family in families for s, members in family.splits.items()
              if set(members) != set(family.tasks)}
    if args.json:
        print(json.dumps({"tasks": {n: {"family": f.name, "instruction": t.instruction,
                                        "paraphrases": list(t.paraphrases)} for n, (f, t) in tasks.items()},
                          "splits": {k: list(v) for f in families for k, v in f.splits.items()},
                          "families": {f.name: {"title": f.title or f.name, "extra": f.extra or None,
                                                "installed": not f.missing()} for f in families}}, indent=2))
        return 0
    width = max(len(n) for n in names)
    print(f"{'task':<{width}}  {'splits':<22}  instruction (paraphrases)")
    for family in families:
        extra = f"the optional {family.extra} extra, " if family.extra else ""
        print(f"\n{family.title or family.name} ({extra}{family.missing() or 'installed'})")
        for n in (n for n in names if tasks[n][0] is family):
            task = tasks[n][1]
            paraphrases = f" ({'; '.join(task.paraphrases)})" if task.paraphrases else ""
            member = ",".join(s for s, members in splits.items() if n in members)
            print(f"{n:<{width}}  {member:<22}  {task.instruction}{paraphrases}")
    print()
    for family in families:
        for split, members in family.splits.items():
            print(f"{split} ({len(members)}): {', '.join(members)}")
    return 0


# -- midas demos --------------------------------------------------------------------------------------------------------
def _summary_lines(episodes, path: Path) -> list[str]:
    import numpy as np

    lengths = np.array([ep.length for ep in episodes])
    lines = [f"dataset {path}: {len(episodes)} episode(s), {int(lengths.sum())} frames"]
    for i, ep in enumerate(episodes):
        lines.append(f"  episode {i}: task {ep.task!r} ({ep.instruction!r}), {ep.length} steps,"
                     f" success={ep.success}, seed {ep.seed}, reset {ep.reset.get('kind')}")
    lines.append(f"  length mean {lengths.mean():.1f}, min {lengths.min()}, max {lengths.max()}")
    return lines


def cmd_demos(args: DemosArgs) -> int:
    from tqdm import tqdm

    from midas.config import EnvConfig
    from midas.data.episodes import write_episodes
    from midas.envs.experts import collect_demonstrations
    from midas.envs.registry import find_task, make_env
    from midas.io import ensure_writable_dir

    family, task = find_task(args.task)  # the task name picks the family
    if not 0 <= args.seed < 2**32:
        raise MidasError(f"--seed is {args.seed}: expected an integer from 0 to 2**32 - 1.")
    if args.num <= 0:
        raise MidasError(f"--num is {args.num}: expected a positive number of demonstrations.")
    out = Path(args.out)
    if out.exists() and not args.overwrite:  # fail before collecting; write_episodes checks again when it writes
        raise MidasError(f"Output folder {str(out)!r} already exists: expected a new path (or pass --overwrite).")
    ensure_writable_dir(out.parent)
    reset_spec = args.reset or family.demo_reset
    reset = family.parse_reset(reset_spec, task.name)
    env = make_env(task.name, reset, EnvConfig(max_episode_steps=args.max_steps, family=family.name), seed=args.seed)
    start = time.time()
    with tqdm(total=args.num, desc=f"demos {task.name}", unit="demo", disable=args.quiet) as bar:
        result = collect_demonstrations(env, args.num, args.seed, args.max_tries, progress=bar,
                                        noise_std=args.noise_std, noise_label=args.noise_label)
    env.close()
    noise = {"noise_std": args.noise_std, "noise_label": args.noise_label} if args.noise_std > 0 else {}
    write_episodes(out, result.episodes, overwrite=args.overwrite,
                   extra_info={"collection": {"task": task.name, "num": args.num, "seed": args.seed,
                                              "reset": reset_spec, **noise,
                                              "attempts": result.attempts, "failures": result.failures}})
    print(f"kept {len(result.episodes)} successful demonstration(s) of {task.name} out of {result.attempts} tries"
          f" ({result.failures} failed and discarded) in {time.time() - start:.1f} s")
    print("\n".join(_summary_lines(result.episodes, out)))
    return 0


# -- midas inspect ------------------------------------------------------------------------------------------------------
def cmd_inspect(args: InspectArgs) -> int:
    from midas.data.episodes import read_episodes, read_info

    episodes = read_episodes(args.path)
    info = read_info(args.path)
    print("\n".join(_summary_lines(episodes, Path(args.path))))
    if "midas" not in info:
        print("  no midas block (a LeRobot dataset): task, seed, reset and final state take their defaults"
              " (docs/data_format.md)")
    collection = info.get("midas", {}).get("collection")
    if collection:
        print(f"  collected with: {json.dumps(collection, sort_keys=True)}")
    return 0


# -- midas pretrain -----------------------------------------------------------------------------------------------------
def with_steps(train, steps: int | None, batch_size: int | None = None):
    """A training config with ``steps`` (and ``batch_size``) where given; the preset's cosine ends at its last step,
    and so does a shorter or longer run's (its warmup kept)."""
    train = _override(train, steps=steps, batch_size=batch_size)
    if steps is not None:
        train = _override(train, decay_steps=max(1, steps - train.warmup_steps))
    return train


def _override(config, **values):
    import dataclasses

    return dataclasses.replace(config, **{k: v for k, v in values.items() if v is not None})


def cmd_pretrain(args: PretrainArgs) -> int:
    from midas.config import get_preset
    from midas.envs.registry import resolve_tasks, tasks_family
    from midas.locks import run_lock
    from midas.policies.generalist.pretrain import held_out_tasks, pretrain

    preset = get_preset(args.preset).pretrain
    split = args.tasks or preset.tasks
    tasks = resolve_tasks(split)
    zero_shot = resolve_tasks(args.zero_shot_tasks) if args.zero_shot_tasks else held_out_tasks(split, tasks)
    tasks_family(tasks + zero_shot)  # one family's tasks, refused before anything is written
    train = with_steps(preset.train, args.steps, args.batch_size)
    config = _override(preset, tasks=split, demos_per_task=args.demos_per_task, eval_episodes=args.eval_episodes,
                       expert_noise_std=args.expert_noise_std, train=train)
    if config.demos_per_task <= 0 or config.eval_episodes <= 0:
        raise MidasError("--demos-per-task and --eval-episodes must be positive: expected integers >= 1.")
    if not config.expert_noise_std >= 0:
        raise MidasError(f"--expert-noise-std is {config.expert_noise_std}: expected a std >= 0.")
    command = "midas " + " ".join(sys.argv[1:]) if args.command_line is None else args.command_line
    with run_lock(Path(args.out), "pretrain"):
        report = pretrain(args.out, tasks, config, seed=args.seed, zero_shot_tasks=zero_shot,
                          command=command, quiet=args.quiet, tensorboard=args.tensorboard, provenance=args.provenance)
    print(Path(args.out, "report.md").read_text())
    print(f"policy: {Path(args.out, 'policy')}  ({report['checkpoint_bytes'] / 1e6:.1f} MB)")
    return 0


# -- midas bc -----------------------------------------------------------------------------------------------------------
def _bc_differences(out: Path, record: dict) -> list[str]:
    """What differs between the inputs a midas bc folder was made from and ``record`` (this command's); refuses a
    folder of another command. A folder from before bc kept run.json is compared with its policy's config.json."""
    from midas.inputs import STAGE1_TYPE

    def differ(name: str, saved, given) -> list[str]:
        return [] if saved == given else [f"{name} ({saved!r} there, {given!r} given)"]

    path = out / "run.json"
    if path.exists():
        saved = json.loads(path.read_text())
        if saved.get("run") != "bc":
            raise MidasError(f"Run folder {str(out)!r} holds a run of another midas command (its run.json): expected"
                             " a new --out, or a midas bc folder to continue.")
    elif (out / "policy" / "config.json").exists():
        meta = json.loads((out / "policy" / "config.json").read_text())
        if meta.get("type") != STAGE1_TYPE:
            return [] if record["from_scratch"] else ["--from-scratch (a from-scratch policy there)"]
        saved = {"task": (meta.get("tasks") or [None])[0], "num_demos": meta.get("demonstrations"),
                 "demo_seeds": meta.get("demo_seeds"), "seed": meta.get("seed"), "stage1": meta.get("stage1"),
                 "from_scratch": False}
    else:
        return []  # a new folder, or one interrupted before bc kept run.json: nothing to compare with
    found = differ("--task", saved.get("task"), record["task"])
    if saved.get("num_demos") != record["num_demos"]:
        found.append(f"demonstrations (K = {saved.get('num_demos')} there, {record['num_demos']} given)")
    elif saved.get("demos_sha256", record["demos_sha256"]) != record["demos_sha256"] or (
            saved.get("demo_seeds", record["demo_seeds"]) != record["demo_seeds"]):
        found.append(f"demonstrations (other episodes than the K = {record['num_demos']} there)")
    found += differ("--seed", saved.get("seed"), record["seed"])
    found += differ("--from-scratch", saved.get("from_scratch"), record["from_scratch"])
    if saved.get("base_sha256", record["base_sha256"]) != record["base_sha256"]:
        found.append("--base (other weights)")
    if _settings_differ(saved.get("stage1"), record["stage1"]):
        found.append("training settings (--preset, --steps, --lr or --set)")
    return found


def _settings_differ(saved, given) -> bool:
    """Whether saved settings differ from the given ones; a field the saved ones lack (added to midas since) is not
    a difference."""
    if isinstance(saved, dict) and isinstance(given, dict):
        return any(_settings_differ(saved[key], given[key]) for key in saved.keys() & given.keys())
    return saved is not None and saved != given


def _check_bc_folder(out: Path, record: dict) -> None:
    found = _bc_differences(out, record)
    if found:
        raise MidasError(f"Run folder {str(out)!r} holds Stage I of other inputs: {'; '.join(found)}: expected a new"
                         " --out, or the same inputs to continue it.")


def cmd_bc(args: BcArgs) -> int:
    import dataclasses

    from midas.data.episodes import read_episodes
    from midas.envs.registry import env_spec, find_task
    from midas.inputs import (GENERALIST_TYPE, as_json, base_or_default, check_base, check_demos, check_fits,
                              demos_fingerprint, policy_fingerprint)
    from midas.io import atomic_write_json
    from midas.locks import run_lock
    from midas.policies.generalist.model import GeneralistConfig

    _, task = find_task(args.task)
    episodes = read_episodes(args.demos)
    check_demos(episodes, task.name, args.demos, successes=False)
    if args.num_demos is not None:
        if not 1 <= args.num_demos <= len(episodes):
            raise MidasError(f"--num-demos is {args.num_demos}: expected 1 to {len(episodes)} (the demos in {args.demos!r}).")
        episodes = episodes[:args.num_demos]
    config = _config(args.preset, args.set, task.name)
    stage1 = dataclasses.replace(config.stage1, train=_override(config.stage1.train, steps=args.steps, peak_lr=args.lr))
    if args.from_scratch:  # the generalist's architecture with the state tokens of the task's family
        scratch = GeneralistConfig.for_env(env_spec(config.env))
    else:
        base_path = base_or_default(args.base, task.name)
        base = check_base(base_path, task.name, kind=GENERALIST_TYPE).get("config", {})
        check_fits(f"--base {args.base or 'the shipped generalist'}", base.get("state_dim"),
                   (base.get("chunk_size"), base.get("action_dim")), task.name, env_spec(config.env))
    out = Path(args.out)
    record = as_json({"run": "bc", "task": task.name, "demos": args.demos, "num_demos": len(episodes),
                      "demo_seeds": [ep.seed for ep in episodes], "demos_sha256": demos_fingerprint(episodes),
                      "base": args.base, "base_sha256": None if args.from_scratch else policy_fingerprint(base_path),
                      "from_scratch": args.from_scratch, "seed": args.seed, "preset": args.preset,
                      "set": list(args.set) or None, "steps": args.steps, "lr": args.lr,
                      "stage1": dataclasses.asdict(stage1)})
    _check_bc_folder(out, record)  # before the lock: a folder of other inputs is refused without touching it
    from midas.algos.stage1 import train_from_scratch, train_stage1  # peft: seconds to import, after the checks

    with run_lock(out, "bc"):
        _check_bc_folder(out, record)  # again under the lock: what another command may have written meanwhile
        atomic_write_json(out / "run.json", record)
        if args.from_scratch:
            train_from_scratch(episodes, stage1, out, args.seed, model_config=scratch, quiet=args.quiet,
                               tensorboard=args.tensorboard)  # a generalist folder: no provenance
            print(f"From-scratch policy (K = {len(episodes)}) written to {out / 'policy'}")
        else:
            train_stage1(Path(args.base) if args.base else None, episodes, stage1, out, args.seed, quiet=args.quiet,
                         provenance=args.provenance, tensorboard=args.tensorboard)
            print(f"Stage I policy (pi_base^K, K = {len(episodes)}) written to {out / 'policy'}")
    return 0


# -- midas rl / midas adapt -------------------------------------------------------------------------------------------
def _config(preset: str, overrides: list[str] | None, task: str | None = None):
    """The preset with the --set values; with ``task``, its env family is the task's (``--set env.family``, when
    given, must agree)."""
    import dataclasses

    from midas.config import apply_overrides, get_preset
    from midas.envs.registry import with_task_family

    config = apply_overrides(get_preset(preset), overrides or [])
    if task is None:
        return config
    family_given = any(item.partition("=")[0].strip() == "env.family" for item in overrides or [])
    return dataclasses.replace(config, env=with_task_family(config.env, task, family_given))


def _check_policy_fits(policy, what: str, task: str, config) -> None:
    from midas.envs.registry import env_spec
    from midas.inputs import check_fits, policy_shapes

    check_fits(what, *policy_shapes(policy), task, env_spec(config.env))


def _stage2(run_dir: Path, policy, task: str, episodes, reset_spec: str, config, seed: int, quiet: bool,
            provenance: dict, tensorboard: bool) -> dict:
    from midas.algos.online import Stage2Run
    from midas.envs.registry import get_family

    reset = get_family(config.env).parse_reset(reset_spec, task)
    run = Stage2Run(policy, task, reset, episodes, config, run_dir, seed, quiet=quiet, provenance=provenance,
                    tensorboard=tensorboard)
    return run.train()


RUN_KEYS = ("task", "base", "demos", "reset", "preset", "seed", "set")  # run.json: what a resume is given back
INPUT_NAMES = {"demos_sha256": "the demonstrations in --demos", "base_sha256": "the weights of --base"}


def _run_value(args: RunInputs, key: str):
    """An argument as run.json records it: the --set values as a list, or None (null) when none were given."""
    return (list(args.set) or None) if key == "set" else getattr(args, key)


def _check_new_folder(out: Path) -> None:
    from midas.locks import contents

    if contents(out):
        raise MidasError(f"Run folder {str(out)!r} already exists: expected a new path, or --resume {str(out)!r}.")


def _resume_args(args: RunInputs, command: str) -> None:
    """Fill the arguments of an interrupted run from its run.json, or check a new run's; writes nothing (the run.json
    of a new run is written under the folder's lock, by ``_start_run``)."""
    if args.resume:
        path = Path(args.resume) / "run.json"
        if not path.exists():
            raise MidasError(f"No run to resume in {args.resume!r} (no run.json): expected a folder of midas {command}.")
        saved = json.loads(path.read_text())
        if saved.get("run", command) != command:  # run.json from before "run" was kept: rl, adapt or filtered-bc
            raise MidasError(f"{args.resume!r} is a run folder of midas {saved['run']}: expected one of midas"
                             f" {command}.")
        for key in ("task", "base", "set"):  # None unless given; the run's own values come from run.json
            given = _run_value(args, key)
            if given is not None and given != saved.get(key):
                raise MidasError(f"--{key} cannot change a resumed run ({args.resume!r} was started with"
                                 f" {saved.get(key)!r}): expected --resume RUN_DIR alone"
                                 f"{' or with --online-env-steps N' if command == 'rl' else ''}.")
        for key in RUN_KEYS:
            if key in saved:
                setattr(args, key, tuple(saved[key] or ()) if key == "set" else saved[key])
        args.out = args.resume
        return
    missing = [name for name in ("task", "out") if getattr(args, name) is None]
    if missing:
        raise MidasError(f"--{missing[0]} is required (or --resume RUN_DIR).")
    _check_new_folder(Path(args.out))
    from midas.envs.registry import find_task

    family, task = find_task(args.task)
    args.task = task.name
    _config(args.preset, args.set, args.task)  # bad presets, overrides and resets fail before anything is written
    family.parse_reset(args.reset, args.task)


def _start_run(args: RunInputs, command: str, inputs: dict) -> None:
    """Under the run folder's lock: a new run's folder must still hold nothing, and its run.json (the arguments and
    the fingerprints of the inputs) is written now; a resumed run's inputs must be those it was started with."""
    from midas.inputs import check_resumed_inputs
    from midas.io import atomic_write_json

    out = Path(args.out)
    if args.resume:
        saved = json.loads((out / "run.json").read_text())
        check_resumed_inputs(out, saved.get("inputs", {}), inputs, INPUT_NAMES)
        return
    _check_new_folder(out)
    atomic_write_json(out / "run.json", {"run": command, **{k: _run_value(args, k) for k in RUN_KEYS},
                                         "inputs": inputs})


def _extend_run(args: RlArgs) -> None:
    """Record a new online budget for a resumed run in its run.json, so that later resumes keep it."""
    from midas.io import atomic_write_json, recover_directory

    recover_directory(Path(args.resume) / "state")  # a kill between the two renames of a checkpoint: put it back
    state = Path(args.resume) / "state" / "state.json"
    try:
        done = json.loads(state.read_text())["counters"]["online_env_steps"] if state.exists() else 0
    except (OSError, json.JSONDecodeError, KeyError, TypeError):
        raise MidasError(f"The run state {str(state)!r} cannot be read: expected a checkpoint written by midas rl.") from None
    if args.online_env_steps <= done:
        raise MidasError(f"--online-env-steps {args.online_env_steps}: the run in {args.resume!r} already has {done}"
                         " online chunks; expected more.")
    args.set = (*[item for item in args.set if not item.startswith("stage2.online_env_steps=")],
                f"stage2.online_env_steps={args.online_env_steps}")
    saved = json.loads((Path(args.resume) / "run.json").read_text())
    atomic_write_json(Path(args.resume) / "run.json", saved | {"set": list(args.set)})


def _read_demos(args: RunInputs):
    """The demonstrations of ``--demos``, refused unless they are successes of ``--task``."""
    from midas.data.episodes import read_episodes
    from midas.inputs import check_demos

    episodes = read_episodes(args.demos)
    check_demos(episodes, args.task, args.demos)
    return episodes


def cmd_rl(args: RlArgs) -> int:
    from midas.algos.online import check_stage2
    from midas.inputs import base_or_default, check_base, demos_fingerprint, policy_fingerprint
    from midas.locks import run_lock
    from midas.policies.loading import load_policy

    if not args.resume and not args.demos:
        raise MidasError("--demos is required: expected the dataset of the K demonstrations (from midas demos).")
    if args.online_env_steps is not None and not args.resume:
        raise MidasError("--online-env-steps continues an existing run: expected --resume RUN_DIR (for a new run use"
                         " --set stage2.online_env_steps=N).")
    _resume_args(args, "rl")
    episodes = _read_demos(args)
    base = base_or_default(args.base, args.task)  # run.json keeps args.base: a resume finds the same default
    check_base(base, args.task)
    policy = load_policy(base)
    config = _config(args.preset, args.set, args.task)
    _check_policy_fits(policy, f"--base {args.base or 'the shipped generalist'}", args.task, config)
    check_stage2(policy, config)
    inputs = {"demos_sha256": demos_fingerprint(episodes), "base_sha256": policy_fingerprint(base)}
    with run_lock(Path(args.out), "rl"):
        _start_run(args, "rl", inputs)
        if args.online_env_steps is not None:
            _extend_run(args)
        config = _config(args.preset, args.set, args.task)  # again: a new online budget is in --set now
        result = _stage2(Path(args.out), policy, args.task, episodes, args.reset, config, args.seed, args.quiet,
                         args.provenance, args.tensorboard)
    print(f"{args.task}: Stage II success {100 * result['success_rate']:.1f} % over {result['episodes']} episodes"
          f" (95 % CI {100 * result['ci95'][0]:.1f}-{100 * result['ci95'][1]:.1f}); run folder {args.out}")
    return 0


def cmd_adapt(args: AdaptArgs) -> int:
    """Demos (collected or given), Stage I, evaluation of pi_base^K, Stage II, final evaluation: one run folder."""
    import contextlib

    from midas.algos.online import check_stage2
    from midas.data.episodes import read_episodes, write_episodes
    from midas.envs.experts import collect_demonstrations
    from midas.envs.registry import get_family, make_env
    from midas.evaluation import EVAL_SEED_OFFSET, evaluate
    from midas.inputs import GENERALIST_TYPE, base_or_default, check_base, demos_fingerprint, policy_fingerprint
    from midas.io import atomic_write_json
    from midas.locks import run_lock
    from midas.policies.loading import load_policy
    from midas.provenance import finish

    _resume_args(args, "adapt")
    out = Path(args.out)
    config = _config(args.preset, args.set, args.task)
    reset = get_family(config.env).parse_reset(args.reset, args.task)
    collect = str(args.demos).isdigit()
    if collect and int(args.demos) < 1:
        raise MidasError(f"--demos is {args.demos}: expected K >= 1 demonstrations to collect, or a dataset folder.")
    given = None if collect else _read_demos(args)  # demonstrations of another task fail here, not after Stage I
    base_path = base_or_default(args.base, args.task)
    check_base(base_path, args.task, kind=GENERALIST_TYPE)
    base = load_policy(base_path)
    _check_policy_fits(base, f"--base {args.base or 'the shipped generalist'}", args.task, config)
    check_stage2(base, config)  # Stage I keeps the generalist's embedding and chunk shape
    inputs = {"demos_sha256": None if collect else demos_fingerprint(given),
              "base_sha256": policy_fingerprint(base_path)}
    from midas.algos.stage1 import train_stage1  # peft: seconds to import, after the checks

    with contextlib.ExitStack() as locks:
        locks.enter_context(run_lock(out, "adapt"))
        _start_run(args, "adapt", inputs)
        locks.enter_context(run_lock(out / "stage1", "adapt"))  # a Stage I run folder: midas bc could target it
        locks.enter_context(run_lock(out / "stage2", "adapt"))
        demos = out / "demos"
        if collect:
            if not (demos / "meta" / "info.json").exists():
                env = make_env(args.task, reset, config.env, seed=args.seed)
                collected = collect_demonstrations(env, int(args.demos), args.seed)
                env.close()
                write_episodes(demos, collected.episodes, overwrite=True,
                               extra_info={"collection": {"task": args.task, "num": int(args.demos), "seed": args.seed,
                                                          "reset": args.reset, "attempts": collected.attempts}})
            episodes = read_episodes(demos)
        else:
            demos, episodes = Path(args.demos), given
        if not (out / "stage1" / "policy" / "config.json").exists():
            train_stage1(Path(args.base) if args.base else None, episodes, config.stage1, out / "stage1", args.seed,
                         quiet=args.quiet, provenance=args.provenance, tensorboard=args.tensorboard)
        bc_eval = out / "stage1" / "eval.json"
        if not bc_eval.exists():
            result = evaluate(load_policy(out / "stage1"), args.task, config.stage2.eval_episodes, reset,
                              seed=EVAL_SEED_OFFSET + args.seed, env_config=config.env, quiet=args.quiet)
            atomic_write_json(bc_eval, result.to_dict() | {"provenance": finish(args.provenance)})
        bc = json.loads(bc_eval.read_text())
        rl = _stage2(out / "stage2", load_policy(out / "stage1"), args.task, episodes, args.reset, config, args.seed,
                     args.quiet, args.provenance, args.tensorboard)
        summary = {"task": args.task, "demos": len(episodes), "reset": args.reset, "preset": args.preset,
                   "seed": args.seed, "bc_success_rate": bc["success_rate"], "midas_success_rate": rl["success_rate"],
                   "episodes": rl["episodes"]}  # no provenance: a resume rewrites this; stage1/ and stage2/ keep theirs
        atomic_write_json(out / "summary.json", summary)
    print(f"{args.task}, K = {len(episodes)}: BC (Stage I) {100 * bc['success_rate']:.1f} % ->"
          f" MiDAS (Stage II) {100 * rl['success_rate']:.1f} % over {rl['episodes']} episodes; run folder {out}")
    return 0


def cmd_filtered_bc(args: FilteredBcArgs) -> int:
    from midas.algos.filtered_bc import FilteredBCRun, check_filtered_bc
    from midas.envs.registry import get_family
    from midas.inputs import STAGE1_TYPE, check_base, demos_fingerprint, policy_fingerprint
    from midas.locks import run_lock
    from midas.policies.loading import load_policy

    if not args.resume and (not args.demos or not args.base):
        raise MidasError("--base and --demos are required: expected pi_base^K (a midas bc folder) and its demos.")
    _resume_args(args, "filtered-bc")
    episodes = _read_demos(args)
    check_base(args.base, args.task, kind=STAGE1_TYPE)
    config = _config(args.preset, args.set, args.task)
    base = load_policy(args.base)  # its base checkpoint and adapters load, before anything is written
    _check_policy_fits(base, f"--base {args.base}", args.task, config)
    check_filtered_bc(config)
    inputs = {"demos_sha256": demos_fingerprint(episodes), "base_sha256": policy_fingerprint(args.base)}
    with run_lock(Path(args.out), "filtered-bc"):
        _start_run(args, "filtered-bc", inputs)
        reset = get_family(config.env).parse_reset(args.reset, args.task)
        run = FilteredBCRun(args.base, args.task, reset, episodes, config, Path(args.out), args.seed, quiet=args.quiet,
                            provenance=args.provenance, tensorboard=args.tensorboard)
        result = run.train()
    print(f"{args.task}: Filtered BC success {100 * result['success_rate']:.1f} % over {result['episodes']} episodes"
          f" (95 % CI {100 * result['ci95'][0]:.1f}-{100 * result['ci95'][1]:.1f}); run folder {args.out}")
    return 0


# -- midas bench --------------------------------------------------------------------------------------------------------
def _seeds(text: str) -> list[int]:
    """``3`` means seeds 0, 1, 2; ``0,4`` lists them (``2,`` is seed 2 alone)."""
    try:
        return list(range(int(text))) if "," not in text else [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise MidasError(f"--seeds {text!r} is not a count or a comma-separated list of integers.") from None


def cmd_bench(args: BenchArgs) -> int:
    from midas.backends import make_backend
    from midas.bench import Bench, BenchConfig, expand_grid, split_methods
    from midas.locks import run_lock

    out = Path(args.out)
    # the backend's options are checked (and ray imported) before anything is written; it starts when runs do
    backend = make_backend(args.backend, args.workers, args.address, args.cpus_per_run, args.gpus_per_run,
                           quiet=args.quiet)
    methods = expand_grid(split_methods(args.methods), list(args.grid))
    config = BenchConfig(tasks=[args.tasks], methods=methods, seeds=_seeds(args.seeds),
                         out=out, runs=Path(args.runs or Path("runs", "bench", out.name)), num_demos=args.num_demos,
                         reset=args.reset, preset=args.preset, overrides=list(args.set), base=args.base,
                         episodes=args.episodes, workers=args.workers, tensorboard=args.tensorboard)
    merge = [Path(d) for d in args.merge]
    for folder in merge:
        if not (folder / "runs").is_dir():
            raise MidasError(f"--merge {folder} has no runs/ folder: expected the --out folder of a midas bench.")
    if merge and not args.report_only:
        raise MidasError("--merge only fills the table of --report-only: expected --report-only with it.")
    bench = Bench(config, quiet=args.quiet, backend=backend)
    # the results folder is this bench's alone; run folders are locked by their own midas commands, and the shared
    # demos and Stage I of a (task, seed) by Bench._prerequisites, so benches over one --runs can run side by side
    with run_lock(out, "bench"):
        if args.report_only:
            bench.aggregate(bench.finished(merge))
        else:
            bench.run()
    print((out / "table.md").read_text())
    print(f"table, curves and per-run JSON in {out}; run folders in {config.runs}")
    return 0


# -- midas eval ---------------------------------------------------------------------------------------------------------
def cmd_eval(args: EvalArgs) -> int:
    import contextlib

    from midas.config import EnvConfig
    from midas.envs.registry import env_spec, find_task
    from midas.evaluation import evaluate
    from midas.inputs import base_or_default, check_fits, policy_shapes
    from midas.io import atomic_write_json
    from midas.locks import is_run_folder, run_lock
    from midas.policies.folders import shipped_reference
    from midas.policies.loading import load_policy
    from midas.provenance import finish

    family, task = find_task(args.task)  # the task name picks the family, and the generalist with no --policy
    policy = load_policy(base_or_default(args.policy, task.name, flag="--policy"))
    env_config = EnvConfig(chunk_size=policy.chunk_size, max_episode_steps=args.max_steps, family=family.name)
    check_fits(f"--policy {args.policy or 'the shipped generalist'}", *policy_shapes(policy), task.name,
               env_spec(env_config))
    into_run = args.json is not None and is_run_folder(Path(args.json).parent)
    with run_lock(Path(args.json).parent, "eval") if into_run else contextlib.nullcontext():
        result = evaluate(policy, task.name, args.episodes, args.reset, args.seed, env_config,
                          instruction=args.instruction, num_envs=args.num_envs, quiet=args.quiet,
                          execute_steps=args.execute)
        data = result.to_dict() | {"policy": args.policy or shipped_reference(family.name),
                                   "max_steps": args.max_steps, "num_envs": args.num_envs,
                                   "execute_steps": args.execute or policy.chunk_size,
                                   "provenance": finish(args.provenance)}
        if args.json:
            atomic_write_json(Path(args.json), data)
    lo, hi = result.ci95
    print(f"{result.task}: success {100 * result.success_rate:.1f} % ({sum(result.successes)}/{result.episodes},"
          f" 95 % CI {100 * lo:.1f}-{100 * hi:.1f}), mean length {result.mean_length:.1f} steps, {result.seconds:.0f} s")
    return 0


# -- midas config ------------------------------------------------------------------------------------------------------
def _as_set_value(value) -> str:
    """A config value as ``--set`` takes it: a string as written, anything else as compact JSON."""
    return value if isinstance(value, str) else json.dumps(value, separators=(",", ":"))


def cmd_config(args: ConfigArgs) -> int:
    import textwrap

    from midas.config import PRESETS, describe_type, field_docs, get_preset

    config = _config(args.preset, args.set)
    if args.json:
        print(config.to_json())
        return 0
    fields = field_docs(config)
    if args.section is not None:
        sections = sorted({f.key.split(".")[0] for f in fields})
        if args.section not in sections:
            raise MidasError(f"No config section {args.section!r}: expected one of {sections}.")
        fields = [f for f in fields if f.key.startswith(args.section + ".")]
    others = {name: {f.key: f.value for f in field_docs(get_preset(name))} for name in PRESETS if name != args.preset}
    given = f" with {' '.join('--set ' + s for s in args.set)}" if args.set else ""
    print(f"The {args.preset} preset{given}. --set SECTION.FIELD=VALUE (bc, rl, adapt, filtered-bc, bench) changes one"
          " value: a string as written, anything else as JSON (true, 0.5, [256,256]).")
    section = None
    for f in fields:
        if f.key.rsplit(".", 1)[0] != section:
            section = f.key.rsplit(".", 1)[0]
            node = config
            for part in section.split("."):
                node = getattr(node, part)
            print(f"\n[{section}] {(type(node).__doc__ or '').strip().splitlines()[0]}")
        notes = [describe_type(f.kind)] + ([f.expected] if f.expected else [])
        notes += [f"{name}: {_as_set_value(values[f.key])}" for name, values in others.items()
                  if values.get(f.key, f.value) != f.value]
        print(f"{f.key}={_as_set_value(f.value)}  ({'; '.join(notes)})")
        if f.doc:
            print(textwrap.fill(f.doc, width=118, initial_indent="    ", subsequent_indent="    "))
    return 0


# -- the command line --------------------------------------------------------------------------------------------------
def parse(argv: list[str]) -> Command:
    """The command line (the words after ``midas``) as its command's dataclass (``midas.commands``): tyro makes each
    field a flag and its docstring the flag's help; a mistake prints tyro's message and exits with status 2."""
    from typing import Annotated, Union

    import tyro

    from midas.bench import METHODS

    described = {"bench": f"{BenchArgs.__doc__}; methods: {', '.join(METHODS)}"}
    choices = Union[tuple(Annotated[cls, tyro.conf.subcommand(name, description=described.get(name))]
                          for name, cls in COMMANDS.items())]
    return tyro.cli(choices, prog="midas", args=argv, config=(tyro.conf.FlagCreatePairsOff,),
                    description="MiDAS: adapt generalist robot policies to new tasks from minimal data.")


class Parser:
    """:func:`parse` under argparse's name for it: ``build_parser().parse_args(argv)`` gives the command's
    dataclass."""

    def parse_args(self, argv: list[str] | None = None) -> Command:
        return parse(sys.argv[1:] if argv is None else argv)


def build_parser() -> Parser:
    return Parser()


RUNNERS = {"envs": cmd_envs, "demos": cmd_demos, "inspect": cmd_inspect, "pretrain": cmd_pretrain, "bc": cmd_bc,
           "eval": cmd_eval, "rl": cmd_rl, "adapt": cmd_adapt, "filtered-bc": cmd_filtered_bc, "bench": cmd_bench,
           "config": cmd_config}

# the long commands: SIGINT and SIGTERM make them checkpoint at their next safe point and exit (midas.stop)
STOPS_ON_SIGNALS = ("pretrain", "bc", "rl", "adapt", "filtered-bc")


def main(argv: list[str] | None = None) -> int:
    _quiet_third_party()
    argv = sys.argv[1:] if argv is None else argv
    return run(parse(argv), argv)


def run(args: Command, argv: list[str]) -> int:
    """Run a parsed command; ``argv``, its command line after ``midas``, is the command its provenance records.

    ``main`` calls it on the command line it parsed, ``midas.worker`` on a :class:`midas.commands.Call`.
    """
    from midas import stop
    from midas.provenance import capture
    from midas.runs import check_tensorboard

    _quiet_third_party()
    if isinstance(args, RecordsProvenance):  # at the start: its load is true
        args.provenance = capture(argv)
    try:
        if getattr(args, "tensorboard", False):
            check_tensorboard()  # before anything is written
        with stop.on_signals() if args.name in STOPS_ON_SIGNALS else contextlib.nullcontext():
            return RUNNERS[args.name](args)
    except stop.Interrupted as error:  # a checkpoint was written at a safe point (midas.stop)
        print(f"midas {args.name}: {error.describe(_resume_hint(args))}", file=sys.stderr)
        return error.exit_status
    except MidasError as error:
        print(f"midas {args.name}: error: {error}", file=sys.stderr)
        return 2
    except stop.Aborted as error:
        print(f"midas {args.name}: stopped at once ({error.why}); the last checkpoint and every file already"
              f" written are intact; resume with {_resume_hint(args)}.", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print(f"midas {args.name}: interrupted; files already written are intact.", file=sys.stderr)
        return 130


def _resume_hint(args: Command) -> str:
    """How to continue an interrupted command: --resume for the Stage II commands, the same command for the others."""
    out = getattr(args, "out", None)
    if args.name in ("rl", "adapt", "filtered-bc") and out is not None:
        return f"'midas {args.name} --resume {out}'"
    return f"the same midas {args.name} command (same --out)"


if __name__ == "__main__":
    sys.exit(main())
