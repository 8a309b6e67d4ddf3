"""Stage II diagnosis: does the actor drift off the data and the critic inflate, with no new data?

From a ``midas rl`` run's checkpoint taken at the end of the offline warmup (copied first, so the run is untouched),
run the online updates (4 critic updates and one PA-RL actor update per 4, as the cpu preset) on the fixed replay
and print, every 100 critic updates: the TD target, the mean Q of the data's chunks and of the actor's samples, and
the drift |tanh(mu(s, a_base)) - a_base| per action value. A variant changes one thing (``--set`` overrides of
``stage2``, the actor's std, no actor updates).

Run:  python benchmarks/stage2_drift.py --run runs/rl/hi-warm-snapshot --base runs/rl/hand-insert-s0/stage1
          [--set stage2.parl_steps=0] [--actor-std 0.03] [--actor-lr 1e-5] [--critic-only] [--updates 600]
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch

from midas.algos.online import Stage2Run
from midas.config import apply_overrides, get_preset
from midas.envs.resets import parse_reset
from midas.policies.loading import load_policy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", required=True, help="midas rl run folder whose state is at the end of the warmup")
    parser.add_argument("--base", required=True, help="its pi_base^K")
    parser.add_argument("--set", action="append", default=[], help="stage2 overrides for the online updates")
    parser.add_argument("--actor-std", type=float, default=None, help="set the actor's (state-independent) std")
    parser.add_argument("--actor-lr", type=float, default=None)
    parser.add_argument("--critic-only", action="store_true", help="no actor updates (the control)")
    parser.add_argument("--updates", type=int, default=600, help="critic updates")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(1)
    saved = json.loads((Path(args.run) / "run.json").read_text())  # the midas rl arguments
    state = json.loads((Path(args.run) / "state" / "state.json").read_text())["counters"]
    if state["phase"] != "online" or state["online_env_steps"] != 0:
        raise SystemExit(f"{args.run}: expected a state at the end of the warmup, found {state['phase']}"
                         f" at online step {state['online_env_steps']}")
    tmp = Path(tempfile.mkdtemp())
    try:
        shutil.copytree(args.run, tmp / "run")
        add_missing_fields(tmp / "run" / "state" / "replay")
        config = apply_overrides(get_preset(saved["preset"]), saved["set"] or [])
        run = Stage2Run(load_policy(args.base), saved["task"], parse_reset(saved["reset"], saved["task"]), [], config,
                        tmp / "run", saved["seed"], quiet=True)
        diagnose(run, config, args)
    finally:
        shutil.rmtree(tmp)


def add_missing_fields(folder: Path) -> None:
    """Snapshots from before the replay held ``noise`` and ``mc_return`` (both unused by MiDAS's updates): zeros."""
    from safetensors.numpy import load_file, save_file

    for name in ("main", "success"):
        arrays = load_file(str(folder / f"{name}.safetensors"))
        n = len(arrays["reward"])
        arrays.setdefault("noise", np.zeros_like(arrays["chunk"]))
        arrays.setdefault("mc_return", np.zeros(n, dtype=np.float32))
        save_file(arrays, str(folder / f"{name}.safetensors"))


def diagnose(run: Stage2Run, config, args: argparse.Namespace) -> None:
    agent = run.agent
    agent.config = apply_overrides(config, args.set).stage2
    if args.actor_std is not None:
        with torch.no_grad():
            agent.actor.log_std.bias.fill_(math.log(args.actor_std))
    if args.actor_lr is not None:
        for group in agent.actor_optimizer.param_groups:
            group["lr"] = args.actor_lr
    torch.manual_seed(args.seed)
    print(f"variant: {' '.join(args.set) or '-'} actor_std={args.actor_std} actor_lr={args.actor_lr}"
          f" critic_only={args.critic_only}")
    print("| critic updates | TD target | Q(data chunks) | Q(actor samples) | drift |")
    print("|---|---|---|---|---|")
    for i in range(args.updates + 1):
        metrics = agent.critic_update(run._batch())
        if i % 4 == 0 and not args.critic_only:
            agent.actor_update(run._batch())
        if i % 100 == 0:
            batch = run._batch()
            with torch.no_grad():
                q_data = agent.critics(batch["embedding"], batch["chunk"].flatten(1)[:, None]).mean()
                q_actor = agent.critics(batch["embedding"], agent.actor.sample(batch["embedding"],
                                                                               batch["base_chunk"], 8)).mean()
                drift = (agent.actor.mean_action(batch["embedding"], batch["base_chunk"])
                         - batch["base_chunk"].flatten(1).clamp(-1, 1)).abs().mean()
            print(f"| {i} | {metrics['td_target']:.1f} | {q_data:.1f} | {q_actor:.1f} | {drift:.3f} |", flush=True)


if __name__ == "__main__":
    main()
