"""Stage II update cost: ms per critic-ensemble update, per PA-RL actor update and per warmup step, for the paper and
cpu presets, in float32 (the reference), with ``stage2.precision=bf16``, and with bf16 and ``stage2.compile`` (the fast
path), all in the same run, with the achieved GFLOP/s against measured fp32 and bf16 matmul peaks; beside a naive
reference (a Python loop over J separate critic modules with unfused Adam) and PA-RL without the hoisted state
features; then the RL baselines (DICE-RL, DSRL).

Run:  python benchmarks/update_cost.py [--repeats 30] [--out results/stage2/update_cost.md]
      python benchmarks/update_cost.py --quick     (< 60 s; prints one JSON line last: critic_speedup, parl_speedup)
      python benchmarks/update_cost.py --baselines-only   (DICE-RL fp32 / bf16 and DSRL only, printed)
Inputs are random tensors of the generalist's sizes (embedding 128, chunk 10 x 4); torch on 2 threads; medians.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from _timing import median_ms  # benchmarks/_timing.py
from torch import nn

from midas.algos.algorithms import make_agent
from midas.algos.residual import ResidualAgent
from midas.config import get_preset
from midas.rl.losses import matmul_precision
from midas.rl.networks import Bottleneck, CriticEnsemble, mlp

EMBED, CHUNK = 128, (10, 4)
VALUES = CHUNK[0] * CHUNK[1]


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
    """DICE-RL in fp32 and on its fast path (``dice_rl.precision=bf16``), DSRL as it is (128-wide networks)."""
    rows = []
    for preset in ("paper", "cpu"):
        for algorithm, precision in (("dice-rl", "fp32"), ("dice-rl", "bf16"), ("dsrl", None)):
            config = get_preset(preset)
            config = dataclasses.replace(config, stage2=dataclasses.replace(config.stage2, algorithm=algorithm))
            if precision:
                config = dataclasses.replace(config, dice_rl=dataclasses.replace(config.dice_rl, precision=precision))
            agent, data = make_agent(config, EMBED, CHUNK), batch(config.replay.batch_size)
            critic = median_ms(lambda: agent.critic_update(data), repeats)  # noqa: B023 (timed at once)
            actor = median_ms(lambda: agent.actor_update(data), repeats)  # noqa: B023
            plan = agent.schedule
            per_chunk = plan.critic_updates_per_step * critic + plan.actor_updates_per_step * actor
            rows.append(f"| {preset} | {algorithm}{f' {precision}' if precision else ''} | {critic:.1f} | {actor:.1f} | {plan.critic_updates_per_step}/"
                        f"{plan.actor_updates_per_step} | {per_chunk / 1e3:.2f} |")
    return rows


def matmul_peak_gflops(precision: str, repeats: int) -> float:
    """Throughput of a batched [10, 512, 512] x [10, 512, 512] matmul, the shape of the ensemble's hidden layers."""
    a, b = torch.randn(10, 512, 512), torch.randn(10, 512, 512)
    with matmul_precision(precision):
        ms = median_ms(lambda: torch.bmm(a, b), repeats)
    return 2 * 10 * 512 ** 3 / (ms * 1e6)


def forward_flops(c, rows: int, first_layer_in: int) -> float:
    """Multiply-adds x 2 of one ensemble forward over ``rows`` (state, chunk) rows."""
    sizes = [first_layer_in, *c.hidden, 1]
    return 2.0 * c.num_critics * rows * sum(i * o for i, o in zip(sizes[:-1], sizes[1:]))


def critic_update_gflop(c, size: int) -> float:
    # online forward and backward (~3 forwards) plus the target ensemble's forward
    return 4 * forward_flops(c, size, c.bottleneck_dim + VALUES) / 1e9


def parl_gflop(c, size: int) -> float:
    """The ascent dominates: per step a forward and an input-gradient backward (~2 forwards) over B x M chunks whose
    first layer, hoisted, reads only the chunk; plus the ranking of N + 1 candidates."""
    elites = size * c.elites
    ascent = c.parl_steps * 2 * forward_flops(c, elites, VALUES)
    ranking = forward_flops(c, size * (c.candidates + 1), VALUES)
    return (ascent + ranking) / 1e9


def unhoisted_ascent(critics: CriticEnsemble, embedding: torch.Tensor, actions: torch.Tensor, steps: int) -> None:
    """The reference ascent: every step runs the whole ensemble, the state's part of the first layer included."""
    for p in critics.parameters():
        p.requires_grad_(False)
    for _ in range(steps):
        actions.requires_grad_(True)
        (grad,) = torch.autograd.grad(critics(embedding, actions).mean(0).sum(), actions)
        actions = (actions.detach() + 1e-3 * grad).clamp(-1, 1)
    for p in critics.parameters():
        p.requires_grad_(True)


PATHS = {"fp32": ("fp32", False), "bf16": ("bf16", False), "bf16+compile": ("bf16", True)}
"""The float32 reference, bf16 autocast, and the fast path: bf16 with the critics' forwards compiled (stage2.compile)."""


def measure(preset: str, path: str, repeats: int) -> dict[str, float]:
    config = get_preset(preset)
    precision, compiled = PATHS[path]
    c = dataclasses.replace(config.stage2, precision=precision, compile=compiled)
    size = config.replay.batch_size
    torch.manual_seed(0)
    agent, data = ResidualAgent(EMBED, CHUNK, c), batch(size)
    critic = median_ms(lambda: agent.critic_update(data), repeats)
    started = time.perf_counter()
    agent.actor_update(data)  # compiles the PA-RL forward where the path does (and warms up the others)
    first_s = time.perf_counter() - started
    actor = median_ms(lambda: agent.actor_update(data), max(3, repeats // 5), warmup=1)
    warm_actor = median_ms(lambda: agent.warmup_actor_update(data), repeats)
    return {"critic_ms": critic, "parl_ms": actor, "first_parl_s": first_s,
            "warmup_step_ms": c.warmup_updates * (critic + warm_actor),
            "per_chunk_s": (c.critic_updates_per_step * critic + c.actor_updates_per_step * actor) / 1e3,
            "critic_gflops": critic_update_gflop(c, size) / (critic / 1e3),
            "parl_gflops": parl_gflop(c, size) / (actor / 1e3)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--quick", action="store_true", help="few repeats, no baselines, nothing written; < 60 s")
    parser.add_argument("--baselines-only", action="store_true", help="only the DICE-RL / DSRL table, printed")
    parser.add_argument("--out", default="results/stage2/update_cost.md")
    args = parser.parse_args()
    repeats = 5 if args.quick else args.repeats
    torch.set_num_threads(2)
    if args.baselines_only:
        print("| preset | algorithm | critic update ms | actor update ms | updates per chunk (critic/actor) |"
              " update s per env chunk |\n|---|---|---|---|---|---|\n" + "\n".join(baseline_rows(repeats)))
        return
    peaks = {p: matmul_peak_gflops(p, max(5, repeats)) for p in ("fp32", "bf16")}
    results = {(preset, path): measure(preset, path, repeats) for preset in ("paper", "cpu") for path in PATHS}
    fast = "bf16+compile"
    speedup = {key: results[("paper", "fp32")][key] / results[("paper", fast)][key] for key in ("critic_ms", "parl_ms")}
    summary = {"fast_path": fast, "critic_speedup": round(speedup["critic_ms"], 2),
               "parl_speedup": round(speedup["parl_ms"], 2),
               "critic_ms": {p: round(results[("paper", p)]["critic_ms"], 1) for p in PATHS},
               "parl_ms": {p: round(results[("paper", p)]["parl_ms"], 1) for p in PATHS},
               "first_parl_s": {p: round(results[("paper", p)]["first_parl_s"], 1) for p in PATHS},
               "matmul_peak_gflops": {p: round(v) for p, v in peaks.items()},
               "fast_critic_fraction_of_bf16_peak": round(results[("paper", fast)]["critic_gflops"] / peaks["bf16"], 2),
               "fast_parl_fraction_of_bf16_peak": round(results[("paper", fast)]["parl_gflops"] / peaks["bf16"], 2)}
    rows = []
    for (preset, path), r in results.items():
        c = get_preset(preset).stage2
        rows.append(f"| {preset} | {path} | {r['critic_ms']:.1f} | {r['critic_gflops']:.0f} | {r['parl_ms']:.0f}"
                    f" ({c.candidates}+1/{c.elites}, {c.parl_steps} steps) | {r['parl_gflops']:.0f} |"
                    f" {r['warmup_step_ms']:.0f} ({c.warmup_updates} + {c.warmup_updates}) |"
                    f" {c.critic_updates_per_step}/{c.actor_updates_per_step} | {r['per_chunk_s']:.2f} |"
                    f" {r['first_parl_s']:.1f} |")
    paper = get_preset("paper")
    torch.manual_seed(0)
    critics = CriticEnsemble(EMBED, VALUES, 10, 200, paper.stage2.hidden, layer_norm=True)
    embedding, elites = torch.randn(64, EMBED), torch.rand(64, paper.stage2.elites, VALUES) * 2 - 1
    unhoisted = median_ms(lambda: unhoisted_ascent(critics, embedding, elites, paper.stage2.parl_steps),
                          max(3, repeats // 5), warmup=1)
    lines = ["# Stage II update cost", "", f"`python benchmarks/update_cost.py{' --quick' if args.quick else ''}`", "",
             f"{time.strftime('%Y-%m-%d')}, {platform.machine()}, {torch.get_num_threads()} torch threads, torch"
             f" {torch.__version__}; medians; random inputs of the generalist's sizes. Matmul peak ([10, 512, 512]"
             f" batched): fp32 {peaks['fp32']:.0f} GFLOP/s, bf16 {peaks['bf16']:.0f} GFLOP/s.", "",
             "| preset | path | critic update ms | critic GFLOP/s | PA-RL actor update ms (N+1/M, steps) |"
             " PA-RL GFLOP/s | warmup step ms (critic + actor updates) | updates per chunk (critic/actor) |"
             " update s per env chunk | first PA-RL update s (compiles) |", "|---|---|---|---|---|---|---|---|---|---|",
             *rows, "",
             f"Paper sizes, fp32: the 30-step ascent alone without hoisted state features {unhoisted:.0f} ms;"
             f" critic update as a naive loop of modules with unfused Adam"
             f" {naive_critic_update(paper.stage2, 64, repeats):.1f} ms."]
    if not args.quick:
        lines += ["", "Baselines on the same loop (updates per chunk from each preset's section):", "",
                  "| preset | algorithm | critic update ms | actor update ms | updates per chunk (critic/actor) |"
                  " update s per env chunk |", "|---|---|---|---|---|---|", *baseline_rows(args.repeats)]
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
