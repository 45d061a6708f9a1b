"""Steer heads side by side in closed loop: the same maps, placements and safety settings for each.

``python -m experiments.compare_heads --steer shipped=shipped tuned=runs/steer_ft --out DIR
[--placement cells free] [--robots 4 8 16] [--density 0.1 0.2] [--maps 100] [--seed 7921]``

Each head's cells are :func:`experiments.closed_loop.closed_loop_table` runs into ``DIR/NAME``
(resumable, one settings file per head), so every head meets the same generated maps. The
default seed is :data:`ldh_jax.generate.VALIDATION_SEED`: heads are chosen on maps that the
reported tables (``EVAL_SEED``) never show. ``DIR/compare.csv`` holds one row per head and cell,
``DIR/compare.md`` one line per cell with a column per head (success and its 95% bootstrap
interval over maps), in the order the heads were given, the control first.
"""

from __future__ import annotations

import argparse
import os
import sys

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.core.fileio import atomic_write_csv, atomic_write_text
from ldh_jax.generate import PLACEMENTS, VALIDATION_SEED
from experiments.closed_loop import FIELDS, closed_loop_table

SHIPPED = "shipped"  # as a head's path: the shipped steer head


def parse_heads(items: list[str]) -> list[tuple[str, str | None]]:
    """NAME=W pairs (W ``shipped``: the shipped head) -> [(name, path or None)], names unique."""
    out = []
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path or "/" in name:
            raise InputError(None, "--steer", f"expected NAME=W (a folder name, then a head), got {item!r}")
        if any(name == n for n, _ in out):
            raise InputError(None, "--steer", f"head name {name!r} given twice")
        out.append((name, None if path == SHIPPED else path))
    return out


def compare_table(rows: list[dict], names: list[str]) -> str:
    cells = sorted({(int(r["robots"]), float(r["density"]), r["placement"], r["safety"]) for r in rows})
    by = {(r["head"], int(r["robots"]), float(r["density"]), r["placement"], r["safety"]): r for r in rows}
    lines = ["| robots | density | placement | safety layer | maps | " + " | ".join(names) + " |",
             "|---|---|---|---|---|" + "---|" * len(names)]
    for n, d, p, s in cells:
        maps = next(by[(h, n, d, p, s)]["maps"] for h in names if (h, n, d, p, s) in by)
        vals = []
        for h in names:
            r = by.get((h, n, d, p, s))
            vals.append("–" if r is None else f"{int(r['success'])} [{float(r['ci_low']):.0%}, {float(r['ci_high']):.0%}]")
        lines.append(f"| {n} | {d:.0%} | {p} | {s} | {maps} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def compare_heads(out: str, heads: list[tuple[str, str | None]], robots, densities, placements, safety, maps: int,
                  seed: int = VALIDATION_SEED, progress: bool = True) -> list[dict]:
    rows = []
    for name, path in heads:
        for r in closed_loop_table(os.path.join(out, name), ["learned"], safety, robots, densities, maps, path,
                                   progress=progress, seed=seed, placements=placements):
            rows.append({"head": name, **r})
    atomic_write_csv(os.path.join(out, "compare.csv"), rows, ("head",) + FIELDS)
    atomic_write_text(os.path.join(out, "compare.md"), compare_table(rows, [n for n, _ in heads]) + "\n")
    return rows


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.compare_heads", description=__doc__.split("\n")[0])
    ap.add_argument("--steer", nargs="+", required=True, metavar="NAME=W",
                    help="heads to compare, the control first (W: a head folder, or 'shipped')")
    ap.add_argument("--out", metavar="DIR", required=True, help="output folder (resumable, one subfolder per head)")
    ap.add_argument("--maps", type=int, default=100, help="maps per (robots, density, placement)")
    ap.add_argument("--robots", type=int, nargs="+", default=[4, 8, 16], help="robot counts")
    ap.add_argument("--density", type=float, nargs="+", default=[0.1, 0.2], help="obstacle densities")
    ap.add_argument("--placement", nargs="+", default=list(PLACEMENTS), choices=PLACEMENTS,
                    help="starts and goals at cell centres, anywhere in free space, or both")
    ap.add_argument("--safety", nargs="+", default=["on"], choices=("off", "on"), help="safety-layer settings")
    ap.add_argument("--seed", type=int, default=VALIDATION_SEED,
                    help=f"map seed (default {VALIDATION_SEED}, VALIDATION_SEED: the maps that choose between heads)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if args.maps < 1:
        raise InputError(None, "--maps", f"must be >= 1, got {args.maps}")
    heads = parse_heads(args.steer)
    rows = compare_heads(args.out, heads, args.robots, args.density, args.placement, args.safety, args.maps,
                         args.seed, progress=not args.no_progress)
    print(compare_table(rows, [n for n, _ in heads]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
