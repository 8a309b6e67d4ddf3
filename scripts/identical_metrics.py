"""Fixed-seed tiny runs whose outputs must not change under a refactoring: a behaviour-preserving check.

Runs the tests' tiny configs (tests/test_stage2.py ``make_run``, tests/test_baselines.py ``agent_config`` and
``fbc_config``) of MiDAS, DICE-RL and DSRL on the shared online loop, Filtered BC on a tiny Stage I, and that Stage I's
flow training, then writes each run's ``metrics.jsonl`` with the wall-clock fields dropped (``wall_s``, the flow
trainer's ``seconds``), its ``final_eval.json`` without provenance and seconds, and the SHA-256 of its policy weights::

    OMP_NUM_THREADS=1 nice -n 19 python scripts/identical_metrics.py OUT                 # record
    OMP_NUM_THREADS=1 nice -n 19 python scripts/identical_metrics.py OUT --compare REF   # record, then diff with REF

``--compare`` exits 1 unless every file of OUT is byte-identical to REF's.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
import tempfile
from pathlib import Path

import torch

WALL_CLOCK = ("wall_s", "seconds")
STAGE2_ALGORITHMS = ("midas", "dice-rl", "dsrl")


def metrics_without_wall_clock(path: Path) -> str:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line]
    return "".join(json.dumps({k: v for k, v in row.items() if k not in WALL_CLOCK}) + "\n" for row in rows)


def record(run_dir: Path, out: Path, weights: str | None = None) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.jsonl").write_text(metrics_without_wall_clock(run_dir / "metrics.jsonl"))
    final = run_dir / "final_eval.json"
    if final.exists():
        result = {k: v for k, v in json.loads(final.read_text()).items() if k not in ("provenance", *WALL_CLOCK)}
        (out / "final_eval.json").write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
    if weights is not None:
        (out / "weights.sha256").write_text(hashlib.sha256((run_dir / weights).read_bytes()).hexdigest() + "\n")


def tiny_inputs(work: Path):
    """The tests' fixtures, made here: one door-unlock demonstration, a tiny generalist and a tiny Stage I on it."""
    from midas.algos.stage1 import train_stage1
    from midas.config import FlowTrainConfig, StageIConfig
    from midas.envs.experts import ScriptedExpert, run_expert_episode
    from midas.envs.metaworld_env import ChunkedMetaWorldEnv
    from midas.envs.tasks import TASKS
    from midas.policies import GeneralistConfig, GeneralistPolicy

    env = ChunkedMetaWorldEnv("door-unlock", "fixed", seed=0)
    demo = run_expert_episode(env, ScriptedExpert("door-unlock"), seed=0)
    assert demo.success
    torch.manual_seed(0)
    policy = GeneralistPolicy(GeneralistConfig(width=32, backbone_layers=2, heads=2, ffn_width=64, head_width=64,
                                               head_layers=1))
    policy.encoder([TASKS[t].instruction for t in ("door-unlock", "door-lock", "drawer-open")])
    base = work / "base" / "policy"
    policy.save(base)
    config = StageIConfig(lora_rank=4, lora_alpha=4, train=FlowTrainConfig(steps=6, batch_size=4, warmup_steps=1,
                                                                           decay_steps=6, log_every=1,
                                                                           checkpoint_every=3))
    train_stage1(base, [demo], config, work / "stage1", seed=0, quiet=True)
    return demo, base, work / "stage1"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--compare", type=Path, help="a folder written by an earlier run of this script")
    args = parser.parse_args()
    torch.set_num_threads(1)
    from midas.algos.filtered_bc import FilteredBCRun
    from midas.envs.resets import FixedReset
    from tests.test_baselines import agent_config, fbc_config
    from tests.test_stage2 import make_run

    if args.out.exists():
        shutil.rmtree(args.out)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        demo, base, stage1 = tiny_inputs(work)
        record(stage1 / "train", args.out / "stage1-flow-training", "../policy/adapter.safetensors")
        for algorithm in STAGE2_ALGORITHMS:
            run = make_run(base, demo, work / algorithm, agent_config(algorithm, checkpoint_every=10), seed=3)
            run.train()
            record(work / algorithm, args.out / algorithm, "policy/actor.safetensors")
        run = FilteredBCRun(stage1, demo.task, FixedReset(tuple(demo.config)), [demo], fbc_config(),
                            work / "filtered-bc", seed=1, quiet=True)
        run.train()
        record(work / "filtered-bc", args.out / "filtered-bc", "policy/adapter.safetensors")
    files = sorted(p.relative_to(args.out) for p in args.out.rglob("*") if p.is_file())
    for name in files:
        print(f"{hashlib.sha256((args.out / name).read_bytes()).hexdigest()[:16]}  {name}")
    if args.compare is None:
        return 0
    reference = sorted(p.relative_to(args.compare) for p in args.compare.rglob("*") if p.is_file())
    differ = [str(n) for n in sorted(set(files) | set(reference))
              if not ((args.out / n).exists() and (args.compare / n).exists()
                      and (args.out / n).read_bytes() == (args.compare / n).read_bytes())]
    print(f"compared {len(reference)} files with {args.compare}: "
          + ("all byte-identical" if not differ else f"{len(differ)} differ: {', '.join(differ)}"))
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
