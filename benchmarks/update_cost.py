"""Stage II update cost: ms per critic-ensemble update and per PA-RL actor update, for the paper and cpu presets,
beside a naive reference (a Python loop over J separate critic modules with unfused Adam) measured in the same run;
then the same for the RL baselines on the shared loop (DICE-RL, DSRL).

Run:  python benchmarks/update_cost.py [--repeats 30] [--out results/stage2/update_cost.md]
Inputs are random tensors of the generalist's sizes (embedding 128, chunk 10 x 4); torch on 2 threads; medians.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from _timing import median_ms  # benchmarks/_timing.py
from torch import nn

from midas.algos.agent import make_agent
from midas.algos.residual import ResidualAgent
from midas.config import get_preset
from midas.rl.networks import Bottleneck, mlp

EMBED, CHUNK = 128, (10, 4)


def batch(size: int) -> dict[str, torch.Tensor]:
    return {"embedding": torch.randn(size, EMBED), "next_embedding": torch.randn(size, EMBED),
            "base_chunk": torch.rand(size, *CHUNK) * 2 - 1, "next_base_chunk": torch.rand(size, *CHUNK) * 2 - 1,
            "chunk": torch.rand(size, *CHUNK) * 2 - 1, "reward": -torch.ones(size), "discount": torch.full((size,), 0.99),
            "terminal": torch.zeros(size), "noise": torch.randn(size, *CHUNK), "mc_return": -10 * torch.ones(size),
            "from_success": (torch.arange(size) < size // 5).float()}


def naive_critic_update(config, size: int, repeats: int) -> float:
    """The reference: J nn.Sequential critics in a Python loop, one unfused (for-loop) Adam."""
    values = CHUNK[0] * CHUNK[1]
    bottleneck = Bottleneck(EMBED, config.bottleneck_dim)
    critics = nn.ModuleList(mlp(config.bottleneck_dim + values, config.hidden, 1) for _ in range(config.num_critics))
    params = list(bottleneck.parameters()) + list(critics.parameters())
    optimizer = torch.optim.Adam(params, lr=3e-4, foreach=False)
    data = batch(size)

    def step():
        x = torch.cat([bottleneck(data["embedding"]), data["chunk"].flatten(1)], -1)
        loss = sum(F.mse_loss(q(x)[:, 0], data["reward"]) for q in critics)
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        optimizer.step()

    return median_ms(step, repeats)


def baseline_rows(repeats: int) -> list[str]:
    import dataclasses

    rows = []
    for preset in ("paper", "cpu"):
        for algorithm in ("dice-rl", "dsrl"):
            config = get_preset(preset)
            config = dataclasses.replace(config, stage2=dataclasses.replace(config.stage2, algorithm=algorithm))
            agent, data = make_agent(config, EMBED, CHUNK), batch(config.replay.batch_size)
            critic = median_ms(lambda: agent.critic_update(data), repeats)  # noqa: B023 (timed at once)
            actor = median_ms(lambda: agent.actor_update(data), repeats)  # noqa: B023
            plan = agent.schedule
            per_chunk = plan.critic_updates_per_step * critic + plan.actor_updates_per_step * actor
            rows.append(f"| {preset} | {algorithm} | {critic:.1f} | {actor:.1f} | {plan.critic_updates_per_step}/"
                        f"{plan.actor_updates_per_step} | {per_chunk / 1e3:.2f} |")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--out", default="results/stage2/update_cost.md")
    args = parser.parse_args()
    torch.set_num_threads(2)
    torch.manual_seed(0)
    rows = []
    for preset in ("paper", "cpu"):
        config = get_preset(preset)
        c, size = config.stage2, config.replay.batch_size
        agent = ResidualAgent(EMBED, CHUNK, c)
        data = batch(size)
        critic = median_ms(lambda: agent.critic_update(data), args.repeats)
        actor = median_ms(lambda: agent.actor_update(data), max(3, args.repeats // 5))
        warm = median_ms(lambda: agent.warmup_actor_update(data), args.repeats)
        naive = naive_critic_update(c, size, args.repeats)
        per_chunk = c.critic_updates_per_step * critic + c.actor_updates_per_step * actor
        rows.append(f"| {preset} | {c.num_critics} x {c.hidden} | {size} | {critic:.1f} | {naive:.1f} | {actor:.0f}"
                    f" ({c.candidates}/{c.elites}, {c.parl_steps} steps) | {warm:.1f} | {c.critic_updates_per_step}/"
                    f"{c.actor_updates_per_step} | {per_chunk / 1e3:.2f} |")
    lines = ["# Stage II update cost", "", "`python benchmarks/update_cost.py`", "",
             f"{time.strftime('%Y-%m-%d')}, {platform.machine()}, {torch.get_num_threads()} torch threads, torch"
             f" {torch.__version__}; medians; random inputs of the generalist's sizes.", "",
             "| preset | critics | batch | critic update ms (batched, fused Adam) | naive loop + unfused Adam ms |"
             " PA-RL actor update ms (N/M, steps) | warmup actor update ms | updates per chunk (critic/actor) |"
             " update s per env chunk |", "|---|---|---|---|---|---|---|---|---|", *rows, "",
             "Baselines on the same loop (updates per chunk from each preset's section):", "",
             "| preset | algorithm | critic update ms | actor update ms | updates per chunk (critic/actor) |"
             " update s per env chunk |", "|---|---|---|---|---|---|", *baseline_rows(args.repeats)]
    text = "\n".join(lines) + "\n"
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
