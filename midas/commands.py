"""The arguments of every ``midas`` command, one dataclass each, and :class:`Call`, a command as a value.

``midas.cli`` parses the command line into these dataclasses with tyro, which turns each field into a flag
(``num_demos`` -> ``--num-demos``) and its docstring into the flag's ``--help``. A flag that several commands share
with the same meaning is declared once, in a small dataclass that those commands inherit (``Quiet``, ``Preset``,
``Overrides``, ``RunInputs``...); a command redeclares a field only where its meaning there differs.

:class:`Call` is what ``midas bench`` hands a worker process: the command's name and the options given, checked
against the command's dataclass when the call is made, and the equivalent command line for the run's records.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, Literal

from tyro.conf import Positional, Suppress, UseAppendAction, arg

DEFAULT_RESET = "full"  # the in-distribution protocol resets, chosen in results/stage1/README.md


# -- flags shared by several commands ---------------------------------------------------------------------------------
@dataclass(kw_only=True)
class Quiet:
    quiet: bool = False
    """no progress bars"""


@dataclass(kw_only=True)
class Seed:
    seed: int = 0
    """seed of the run's training (and of the demos it collects); its evaluations use seed + 1000"""


@dataclass(kw_only=True)
class Preset:
    preset: str = "cpu"
    """hyper-parameter preset: paper or cpu"""


@dataclass(kw_only=True)
class Overrides:
    set: Annotated[tuple[str, ...], UseAppendAction, arg(metavar="SECTION.FIELD=VALUE")] = ()
    """override one config value (JSON), e.g. --set stage2.online_env_steps=2000; `midas config` lists them all"""


@dataclass(kw_only=True)
class Reset:
    reset: str = DEFAULT_RESET
    """reset distribution of demos, training and evaluation: Meta-World full, fixed[:V] or near:R[:V]; LIBERO full
    or fixed[:I]"""


@dataclass(kw_only=True)
class TensorBoard:
    tensorboard: bool = False
    """also write metrics.jsonl's numbers as TensorBoard scalars to tensorboard/ beside it (the tensorboard extra)"""


@dataclass(kw_only=True)
class RecordsProvenance:
    """A command that writes results records the commit, command, times and load it ran with (midas.provenance)."""

    provenance: Suppress[dict[str, Any] | None] = None  # set by midas.cli when the command starts, not a flag


@dataclass(kw_only=True)
class Command:
    """The arguments of one midas command; ``name`` is the command's."""

    name: ClassVar[str]


# -- the commands -----------------------------------------------------------------------------------------------------
@dataclass(kw_only=True)
class EnvsArgs(Command):
    """list the tasks of every env family (Meta-World; LIBERO, an optional extra), their instructions and the splits"""

    name: ClassVar[str] = "envs"
    split: str | None = None
    """only the tasks of this split (MT50, ML45-train, ML45-test, ML10-train, ML10-test, LIBERO-10, LIBERO-Object,
    LIBERO-Spatial) or these tasks (a,b)"""
    json: bool = False
    """print machine-readable JSON"""


@dataclass(kw_only=True)
class DemosArgs(Quiet, Command):
    """collect successful scripted-expert demonstrations of a task"""

    name: ClassVar[str] = "demos"
    task: str
    """task name, e.g. door-lock (Meta-World) or libero-10-3 (LIBERO); the name picks the env family"""
    num: int = 1
    """K: successful demonstrations to keep"""
    seed: int = 0
    """seed of the reset configurations"""
    reset: str | None = None
    """reset distribution (default: the family's, near:0.02 for Meta-World, full for LIBERO): Meta-World full,
    fixed[:V] or near:R[:V] (R metres around variation V); LIBERO full or fixed[:I] (canonical init state I)"""
    out: str
    """output dataset folder (LeRobot v3.0 layout); must not exist yet"""
    max_tries: int | None = None
    """give up after this many episodes (default 10 x num)"""
    max_steps: int = 500
    """primitive-step limit of an episode"""
    noise_std: float = 0.0
    """std of a Gaussian offset per action value, drawn every chunk and held over it, added to the expert's executed
    actions (0: the clean expert; not in the paper, whose demonstrations are a human's)"""
    noise_label: Literal["expert", "executed"] = "expert"
    """with --noise-std: store the expert's own action at each state the noise led to ("expert": recovery
    demonstrations, DART-style) or the executed noisy action ("executed")"""
    overwrite: bool = False
    """replace an existing output folder (only once complete)"""


@dataclass(kw_only=True)
class InspectArgs(Command):
    """validate a demonstration/rollout dataset and summarise it"""

    name: ClassVar[str] = "inspect"
    path: Positional[str]
    """dataset folder"""


@dataclass(kw_only=True)
class PretrainArgs(RecordsProvenance, TensorBoard, Quiet, Seed, Preset, Command):
    """pretrain the embedded generalist on scripted demos of many tasks of one env family (resumable)"""

    name: ClassVar[str] = "pretrain"
    tasks: str | None = None
    """splits or tasks, comma-separated, of one env family (default: the preset's, ML45-train; LIBERO:
    LIBERO-Object,LIBERO-Spatial)"""
    demos_per_task: int | None = None
    """scripted demos per task (default: preset's, 50)"""
    out: str
    """run folder; running again on it resumes"""
    zero_shot_tasks: str | None = None
    """held-out tasks evaluated zero-shot (default: the split's held-out one, ML45-test for ML45-train, LIBERO-10
    for LIBERO-Object and LIBERO-Spatial)"""
    steps: int | None = None
    """training steps (default: preset's); the learning rate's cosine decay then ends at the last step"""
    batch_size: int | None = None
    """batch size (default: preset's)"""
    eval_episodes: int | None = None
    """evaluation episodes per task (default: preset's, 50)"""
    expert_noise_std: float | None = None
    """std of the held Gaussian offset added to the scripted experts' actions while collecting (default: preset's,
    0: deterministic experts); see pretrain.expert_noise_std in `midas config`"""
    command_line: str | None = None
    """the command line report.md names (default: this one)"""


@dataclass(kw_only=True)
class BcArgs(TensorBoard, RecordsProvenance, Quiet, Seed, Overrides, Preset, Command):
    """Stage I: LoRA behaviour cloning of the generalist on K demonstrations (resumable)"""

    name: ClassVar[str] = "bc"
    task: str
    """task the demonstrations show (Meta-World or LIBERO: the name picks the env family)"""
    demos: str
    """demonstration dataset (from midas demos)"""
    num_demos: int | None = None
    """K: use only the first K demonstrations (default: all)"""
    out: str
    """run folder (OUT/policy is pi_base^K); running again on it resumes"""
    base: str | None = None
    """base generalist checkpoint (default: the one shipped for the task's family)"""
    steps: int | None = None
    """override the preset's training steps"""
    lr: float | None = None
    """override the preset's peak learning rate"""
    from_scratch: bool = False
    """comparison: train the generalist's architecture from random weights instead (no LoRA, no base)"""


@dataclass(kw_only=True)
class EvalArgs(RecordsProvenance, Quiet, Command):
    """evaluate a policy: success rate with a 95 % CI, mean episode length, JSON"""

    name: ClassVar[str] = "eval"
    policy: str | None = None
    """policy folder, or the run folder of a finished midas pretrain, bc, rl, adapt or filtered-bc (a Stage II run
    acts as its final evaluation did); default: the generalist shipped for the task's family"""
    task: str
    """task name, Meta-World or LIBERO (the name picks the env family)"""
    episodes: int = 50
    """evaluation episodes"""
    reset: str = "full"
    """Meta-World full, fixed[:V] or near:R[:V]; LIBERO full or fixed[:I]"""
    seed: int = 1000
    """seed of the resets and flow noise (the protocol's run seed + 1000: never the demonstrations' resets)"""
    instruction: str | None = None
    """override the task's instruction (language tests)"""
    max_steps: int = 500
    """primitive-step limit of an episode"""
    num_envs: int = 10
    """environment copies run in lockstep"""
    execute: int | None = None
    """actions of each sampled chunk executed before the policy is queried again (a receding-horizon diagnostic;
    default: the whole chunk, the chunked MDP's)"""
    json: str | None = None
    """write the results here as JSON"""


@dataclass(kw_only=True)
class RunFolder:
    task: str | None = None
    """task name, Meta-World or LIBERO (required unless --resume; the name picks the env family)"""
    base: str | None = None
    """pi_base^K: a midas bc run or policy folder"""
    demos: str | None = None
    """the K demonstrations (dataset folder from midas demos)"""
    out: str | None = None
    """run folder (must be new)"""
    resume: Annotated[str | None, arg(metavar="RUN_DIR")] = None
    """continue an interrupted run"""


@dataclass(kw_only=True)
class RunInputs(TensorBoard, RecordsProvenance, Quiet, Seed, Overrides, Preset, Reset, RunFolder):
    """What midas rl, adapt and filtered-bc are given; a resumed run takes them back from its run.json.

    (A dataclass's fields follow its bases' from the last base to the first: these flags list in that order.)
    """


@dataclass(kw_only=True)
class RlArgs(RunInputs, Command):
    """Stage II: MiDAS residual RL on a given pi_base^K (resumable); DICE-RL and DSRL with --set
    stage2.algorithm=dice-rl|dsrl"""

    name: ClassVar[str] = "rl"
    base: str | None = None
    """pi_base^K: a midas bc run or policy folder (default: the generalist shipped for the task's family, i.e. the
    no-Stage-I ablation)"""
    online_env_steps: Annotated[int | None, arg(metavar="N")] = None
    """with --resume: continue the run, finished or not, to N online chunks (keeps final_eval_<chunks>.json)"""


@dataclass(kw_only=True)
class AdaptArgs(RunInputs, Command):
    """demos, Stage I, Stage II and final evaluation in one run folder (resumable)"""

    name: ClassVar[str] = "adapt"
    base: str | None = None
    """base generalist checkpoint (default: the one shipped for the task's family)"""
    demos: str | None = "1"
    """K (collect K scripted demonstrations) or a dataset folder"""


@dataclass(kw_only=True)
class FilteredBcArgs(RunInputs, Command):
    """baseline: rounds of rollouts of pi_base^K, successes kept, Stage I retrained on them (resumable)"""

    name: ClassVar[str] = "filtered-bc"
    demos: str | None = None
    """the K demonstrations pi_base^K was cloned on"""


@dataclass(kw_only=True)
class BenchArgs(TensorBoard, Quiet, Overrides, Preset, Reset, Command):
    """a resumable grid of tasks x methods x seeds (on this machine or a Ray cluster), aggregated into side-by-side
    tables"""

    name: ClassVar[str] = "bench"
    tasks: str = "ML45-test"
    """split (ML45-test, LIBERO-10, ...) or comma-separated tasks"""
    methods: str = "zero-shot,bc,midas"
    """comma-separated methods (listed above; README.md and docs/architecture.md say what each is); METHOD@KEY=VALUE,...
    is an rl / filtered-bc method with config values of its own (what --grid makes)"""
    seeds: str = "3"
    """number of seeds (0..N-1) or a comma-separated list ('2,' = seed 2)"""
    out: str
    """results folder: table.md, curves/, results.json, runs/"""
    runs: str | None = None
    """run folders (default: runs/bench/NAME-OF-OUT; not for git)"""
    num_demos: int = 1
    """K demonstrations per (task, seed)"""
    base: str | None = None
    """base generalist checkpoint (default: the one shipped for the task's family)"""
    episodes: int = 50
    """evaluation episodes of every reported number"""
    workers: int = 2
    """runs at a time, each single-threaded (local backend; on Ray the cluster's free CPUs decide)"""
    backend: Literal["local", "ray"] = "local"
    """where the runs execute: local (worker processes here) or ray (each run a Ray task; the ray extra). With ray,
    run folders (--runs, --out, --base) must lie on storage every node reaches under the same path"""
    address: str | None = None
    """with --backend ray: the cluster to run on, HOST:PORT as `ray start --head` prints it, or auto (default: a
    local Ray cluster started for this command)"""
    cpus_per_run: float | None = None
    """with --backend ray: CPUs each run declares to Ray (default 1: a run is single-threaded)"""
    gpus_per_run: float | None = None
    """with --backend ray: GPUs each run declares to Ray (default 0: midas runs on the CPU today)"""
    grid: Annotated[tuple[str, ...], UseAppendAction, arg(metavar="SECTION.FIELD=V1,V2,...")] = ()
    """run each rl / filtered-bc method once per combination of these values, as a method of its own
    (METHOD@SECTION.FIELD=V,...), e.g. --grid stage2.parl_steps=10,30 --grid stage2.exploration_std=0.05,0.1"""
    report_only: bool = False
    """aggregate the finished runs, run nothing"""
    merge: Annotated[tuple[str, ...], UseAppendAction, arg(metavar="RESULTS_DIR")] = ()
    """with --report-only: another bench's --out, whose per-run JSON fill the cells without a run folder here"""


@dataclass(kw_only=True)
class ConfigArgs(Overrides, Preset, Command):
    """list every config value that --set changes: SECTION.FIELD=VALUE, its type and range, the other presets'
    value where it differs, and what it means (the dataclasses of midas/config.py)"""

    name: ClassVar[str] = "config"
    section: str | None = None
    """only this section: env, replay, pretrain, stage1, stage2, dice_rl, dsrl or filtered_bc"""
    json: bool = False
    """print the resolved config (the preset with the --set values) as JSON instead"""


COMMANDS: dict[str, type[Command]] = {cls.name: cls for cls in (
    EnvsArgs, DemosArgs, PretrainArgs, BcArgs, EvalArgs, RlArgs, AdaptArgs, FilteredBcArgs, BenchArgs, InspectArgs,
    ConfigArgs)}
"""Every command by name, in the order ``midas --help`` lists them."""


# -- a command as a value ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Call:
    """One midas command: its name and the options given, in the order its command line lists them.

    ``Call("eval", task="door-lock", episodes=50, quiet=True)`` is ``midas eval --task door-lock --episodes 50
    --quiet``: :meth:`args` is the command's dataclass (what ``midas.cli.run`` runs), :meth:`argv` the equivalent
    command line, which the run's records and provenance cite. An unknown option or a value of the wrong type is a
    TypeError when the call is made (a programmer's mistake, not a user's).
    """

    command: str
    options: dict[str, Any]

    def __init__(self, command: str, **options: Any):
        object.__setattr__(self, "command", command)
        object.__setattr__(self, "options", options)
        self.args()  # checks the options now, in the caller, rather than in the worker

    def args(self) -> Command:
        cls = COMMANDS[self.command]
        hints = typing.get_type_hints(cls, include_extras=False)
        fields = {f.name for f in dataclasses.fields(cls) if f.init}
        unknown = set(self.options) - fields
        if unknown:
            raise TypeError(f"midas {self.command} has no option {sorted(unknown)[0]!r}")
        return cls(**{key: _as_field(self.command, key, value, hints[key]) for key, value in self.options.items()})

    def argv(self) -> list[str]:
        """The arguments after ``midas``: ``--name value`` per option in order, a flag alone when true, one
        ``--name item`` per item of a repeatable option; None, false and empty options are left out."""
        words = [self.command]
        hints = typing.get_type_hints(COMMANDS[self.command], include_extras=True)
        positional = {key for key, kind in hints.items() if _POSITIONAL in getattr(kind, "__metadata__", ())}
        for key, value in self.options.items():
            flag = "--" + key.replace("_", "-")
            if value is None or value is False:
                continue
            if key in positional:
                words.append(str(value))
            elif value is True:
                words.append(flag)
            elif isinstance(value, (list, tuple)):
                words += [w for item in value for w in (flag, str(item))]
            else:
                words += [flag, str(value)]
        return words

    def command_line(self) -> str:
        """``midas ARGS`` as the run records show it (words joined by spaces, as midas bench always wrote them)."""
        return " ".join(["midas", *self.argv()])

    def to_json(self) -> str:
        return json.dumps({"command": self.command, "options": self.options})

    @classmethod
    def from_json(cls, text: str) -> Call:
        data = json.loads(text)
        return cls(data["command"], **data["options"])


_POSITIONAL = typing.get_args(Positional[str])[1]  # tyro's marker of a positional argument


def _as_field(command: str, key: str, value: Any, kind: Any) -> Any:
    """``value`` (a Python value, or its JSON) as the field of type ``kind`` holds it, else a TypeError."""
    from midas.config import describe_type, typed_value

    try:
        return typed_value(value, kind)
    except ValueError:
        flag = "--" + key.replace("_", "-")
        raise TypeError(f"midas {command} {flag} is {value!r}: expected {describe_type(kind)}") from None
