"""Compare one method's runs, gathered from several bench results folders (one per cell), with the methods of a
reference bench (a Table 1), paired over the (task, seed) cells both have.

Run:  python benchmarks/paired_cells.py CELLS_DIR [CELLS_DIR ...] --method midas \
          --reference results/table1-defaults/results.json [--label "MiDAS, chunk noise"] \
          [--also OTHER_CELLS_DIR METHOD LABEL] [--out results/.../table.md] [--plot results/.../curves.png]
CELLS_DIR holds bench ``--out`` folders (each with a results.json); the method's runs in them (in all of them, when
several are given) are the new column.
``--also`` adds another cells folder's runs of METHOD as one more reference column named LABEL. Each
comparison prints n, the mean difference, its 95 % bootstrap interval and the sign-flip p-value (``midas.stats``).
``--plot`` draws each cell's learning curves (the new method and every ``--also`` method with curves) against the
cell's BC success, one panel per cell.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from midas.stats import compare


def cell_runs(folder: Path) -> list[dict]:
    """Every run record of the bench results folders under ``folder`` (one per cell)."""
    files = sorted(folder.glob("*/results.json"))
    if not files:
        raise SystemExit(f"{folder} holds no */results.json: expected a folder of midas bench --out folders.")
    return [r for f in files for r in json.loads(f.read_text())["runs"]]


def success_by_cell(runs: list[dict], method: str) -> dict[tuple[str, int], float]:
    return {(r["task"], r["seed"]): 100 * r["success_rate"] for r in runs if r["method"] == method}


def curves_by_cell(runs: list[dict], method: str) -> dict[tuple[str, int], list[float]]:
    """Each cell's learning curve (success in percent, every evaluation) for the runs of ``method`` that have one."""
    return {(r["task"], r["seed"]): [100 * c["success_rate"] for c in r["curve"]]
            for r in runs if r["method"] == method and r.get("curve")}


COLLAPSE_POINTS = 15.0  # issue 16's measure: a curve evaluation this far below pi_base^1 (the cell's BC)


def collapse_points(curve: list[float], start: float) -> list[int]:
    """Indices of a learning curve's evaluations (percent; index 0 is the one right after the warmup) that lie more
    than COLLAPSE_POINTS below ``start``."""
    return [i for i, point in enumerate(curve) if point < start - COLLAPSE_POINTS]


def plot_cell_curves(curves: dict[str, dict[tuple[str, int], list[dict]]], bc: dict[tuple[str, int], float],
                     cells: list[tuple[str, int]], path: Path) -> None:
    """One panel per cell: success (%) against chunked env steps (collection included) for each labelled method's
    curve in that cell, and the cell's BC (pi_base^1) as a dashed line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = min(4, len(cells))
    rows = -(-len(cells) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(3.4 * columns, 2.6 * rows), squeeze=False, sharey=True)
    for ax, cell in zip(axes.flat, cells):
        for i, (label, by_cell) in enumerate(curves.items()):
            if cell in by_cell:
                curve = by_cell[cell]
                ax.plot([p["env_steps"] for p in curve], [100 * p["success_rate"] for p in curve], color=f"C{i}",
                        marker="o", ms=2.5, lw=1.2, label=label)
        if cell in bc:
            ax.axhline(bc[cell], color="gray", ls="--", lw=1, label="BC (pi_base^1)")
        ax.set_title(f"{cell[0]} s{cell[1]}", fontsize=9)
        ax.set_ylim(-3, 103)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
    for ax in axes.flat[len(cells):]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("chunked env steps", fontsize=8)
    for ax in axes[:, 0]:
        ax.set_ylabel("success %", fontsize=8)
    handles = {label: handle for ax in axes.flat for handle, label in zip(*ax.get_legend_handles_labels())}
    fig.legend(handles.values(), handles.keys(), loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def average(success: dict[tuple[str, int], float], cells: dict[tuple[str, int], float]) -> str:
    """Mean success over ``cells`` ("-" unless ``success`` has every one of them, so the averages compare)."""
    if not cells or any(cell not in success for cell in cells):
        return "-"
    return f"{sum(success[cell] for cell in cells) / len(cells):.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cells", type=Path, nargs="+")
    parser.add_argument("--method", default="midas")
    parser.add_argument("--reference", type=Path, required=True)
    parser.add_argument("--label", default=None, help="the new column's name (default: METHOD (new))")
    parser.add_argument("--also", nargs=3, action="append", default=[], metavar=("CELLS_DIR", "METHOD", "LABEL"),
                        help="another cells folder whose METHOD runs join the reference as column LABEL")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--plot", type=Path, default=None, help="a PNG of each cell's learning curves")
    parser.add_argument("--plot-reference", nargs="+", default=[], metavar="METHOD[=LABEL]",
                        help="also plot these reference methods' curves (labelled LABEL, default 'METHOD (reference)')")
    args = parser.parse_args()
    new_runs = [r for folder in args.cells for r in cell_runs(folder)]
    new = success_by_cell(new_runs, args.method)
    curves = {cell: [round(point) for point in curve]
              for cell, curve in curves_by_cell(new_runs, args.method).items()}
    reference_runs = json.loads(args.reference.read_text())["runs"]
    label = args.label or f"{args.method} (new)"
    plotted = {label: {(r["task"], r["seed"]): r["curve"] for r in new_runs
                       if r["method"] == args.method and r.get("curve")}}
    for folder, method, name in args.also:
        also = [r | {"method": name} for r in cell_runs(Path(folder)) if r["method"] == method]
        if not also:
            raise SystemExit(f"--also {folder} has no runs of method {method!r}: expected a method its benches ran.")
        reference_runs += also
        plotted.setdefault(name, {}).update({(r["task"], r["seed"]): r["curve"] for r in also if r.get("curve")})
    methods = sorted({r["method"] for r in reference_runs if r["method"] != "zero-shot"})
    reference = {m: success_by_cell(reference_runs, m) for m in methods}
    for item in args.plot_reference:
        method, _, name = item.partition("=")
        if method not in methods:
            raise SystemExit(f"--plot-reference {method!r} is not a method of {args.reference}: expected one of "
                             f"{', '.join(methods)}.")
        plotted[name or f"{method} (reference)"] = {(r["task"], r["seed"]): r["curve"] for r in reference_runs
                                            if r["method"] == method and r.get("curve")}
    lines = [f"| cell | {' | '.join(methods)} | {label} | {label}: curve (%, every evaluation) |",
             "|---|" + "---|" * (len(methods) + 2)]
    collapsed, collapsed_online = [], []
    for cell in sorted(new):
        row = [f"{reference[m][cell]:.0f}" if cell in reference[m] else "-" for m in methods]
        start = reference.get("bc", {}).get(cell)
        below = collapse_points(curves.get(cell, []), start) if start is not None else []
        mark = ""
        if below:
            collapsed.append(cell)
            mark = " (collapse)" if below[-1] > 0 else " (collapse right after the warmup only)"
            if below[-1] > 0:
                collapsed_online.append(cell)
        lines.append(f"| {cell[0]} s{cell[1]} | {' | '.join(row)} | **{new[cell]:.0f}** | {curves.get(cell, [])}{mark} |")
    averages = [average(reference[m], new) for m in methods]
    lines.append(f"| **average over the {len(new)} cells** | {' | '.join(averages)} | **{average(new, new)}** | |")
    if "bc" in reference:  # the same count for every reference method that has learning curves, over the same cells
        counts = []
        for m in methods:
            curves_m = curves_by_cell(reference_runs, m)
            counts.append(f"{sum(bool(collapse_points(curves_m[c], reference['bc'][c])) for c in new)}"
                          if all(c in curves_m and c in reference["bc"] for c in new) else "-")
        lines.append(f"| cells whose curve dips > {COLLAPSE_POINTS:.0f} points below BC | {' | '.join(counts)} | "
                     f"**{len(collapsed)}** | |")

        def names(cells: list[tuple[str, int]]) -> str:
            return f" ({', '.join(f'{t} s{s}' for t, s in cells)})" if cells else ""
        lines += ["", f"Collapse (a curve evaluation more than {COLLAPSE_POINTS:.0f} points below the cell's BC, "
                  f"pi_base^1): {len(collapsed)} of {len(new)} cells counting the evaluation right after the warmup"
                  f"{names(collapsed)}; {len(collapsed_online)} of {len(new)} counting only the online ones"
                  f"{names(collapsed_online)}."]
    lines += ["", f"Paired over the cells both have: {label} - reference method (percentage points).", "",
              "| against | n | mean | 95 % CI | p | |", "|---|---|---|---|---|---|"]
    for m in methods:
        c = compare(new, reference[m])
        interval = f"[{c['ci95'][0]:+.1f}, {c['ci95'][1]:+.1f}]" if c["ci95"] else "- (too few pairs)"
        p = f"{c['p_value']:.3g}" if c["p_value"] is not None else "-"
        mean = f"{c['mean_difference']:+.1f}" if c["n"] else "-"
        lines.append(f"| {m} | {c['n']} | {mean} | {interval} | {p} | {'**significant**' if c['significant'] else ''} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_suffix(".tmp")
        tmp.write_text(text)
        tmp.replace(args.out)
    if args.plot:
        plot_cell_curves({name: by_cell for name, by_cell in plotted.items() if by_cell}, reference.get("bc", {}),
                         sorted(new), args.plot)


if __name__ == "__main__":
    main()
