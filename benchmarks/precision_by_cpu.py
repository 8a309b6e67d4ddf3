"""Whether bfloat16 pays on this CPU: ms per MiDAS critic update at the cpu preset's sizes, fp32 and bf16, eager and
compiled, and what ``stage2.precision="auto"`` resolves to here.

Run:  python benchmarks/precision_by_cpu.py [--threads 1] [--batch 64] [--repeats 30]
Prints one table and, last, one JSON line. On a CPU without AVX-512 BF16 / AMX oneDNN emulates bfloat16, so bf16 is
far slower than fp32 there; with them it is faster (results/stage2/update_cost_fast.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform

import torch
from _timing import median_ms  # benchmarks/_timing.py
from update_cost import CHUNK, EMBED, batch  # benchmarks/update_cost.py

from midas.algos.residual import ResidualAgent
from midas.config import get_preset
from midas.provenance import cpu_has_fast_bf16
from midas.rl.losses import resolved_precision


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--batch", type=int, default=get_preset("cpu").replay.batch_size)
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    preset = get_preset("cpu").stage2
    data = batch(args.batch)
    results = {}
    for precision in ("fp32", "bf16"):
        for compiled in (False, True):
            agent = ResidualAgent(EMBED, CHUNK, dataclasses.replace(preset, precision=precision, compile=compiled))
            results[f"{precision}{' compiled' if compiled else ''}"] = median_ms(lambda: agent.critic_update(data),
                                                                                args.repeats)
    print(f"CPU: {platform.processor() or platform.machine()}, torch {torch.__version__}, {args.threads} thread(s), "
          f"batch {args.batch}; AVX-512 BF16 or AMX: {cpu_has_fast_bf16()} -> precision=auto is "
          f"{resolved_precision('auto')}\n")
    print("| path | ms per critic update |\n|---|---|")
    for name, ms in results.items():
        print(f"| {name} | {ms:.1f} |")
    print(json.dumps({"cpu_bf16": cpu_has_fast_bf16(), "auto": resolved_precision("auto"),
                      **{k.replace(" ", "_") + "_ms": round(v, 1) for k, v in results.items()}}))


if __name__ == "__main__":
    main()
