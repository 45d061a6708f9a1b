"""The README's main job, timed twice: with an empty compilation cache, then with the one the first run filled.

``python -m experiments.bench.main_job --out docs/results/main_job``

Runs ``python -m experiments.evaluate`` (the main job's command, its defaults) into two
fresh folders, one after the other, with ``LDH_JAX_COMPILE_CACHE`` pointing at a new
folder: the first run compiles every kernel, the second loads them from the cache. Keeps
each run's ``results.csv`` and ``summary.md`` under ``OUT/first`` and ``OUT/second``, and
writes ``OUT/timing.json``: each run's wall clock (process start to exit) and each cell's
compilation seconds. The planning budgets are time budgets, so the solved counts of the
two runs may differ on a loaded machine.
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import shutil
import sys

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.core.fileio import atomic_write_json

from ldh_jax.core.machine import cpu_model
from experiments.bench.cold_warm import cold_and_warm

COMMAND = [sys.executable, "-m", "experiments.evaluate", "--no-progress"]


def cell_compile_seconds(results_csv: str) -> dict[str, float]:
    """``{config/planner/variant: compilation seconds}`` of a results file (the most any of its maps counted)."""
    with open(results_csv) as fh:
        rows = list(csv.DictReader(fh))
    cells: dict[str, float] = {}
    for r in rows:
        if not r["compile_seconds"]:  # a closed-loop (rollout) cell does not time its compilation apart
            continue
        key = f"{r['config']}/{r['planner']}/{r['variant']}"
        cells[key] = max(cells.get(key, 0.0), float(r["compile_seconds"]))
    return cells


def run(out: str, extra: list[str]) -> dict:
    def measure(name: str, folder: str, wall: float) -> dict:
        cells = cell_compile_seconds(os.path.join(folder, "results.csv"))
        print(f"{name} run: {wall:.1f} s, {sum(cells.values()):.1f} s of it compiling", flush=True)
        target = os.path.join(out, name)
        os.makedirs(target, exist_ok=True)
        for f in ("results.csv", "summary.md"):
            shutil.copyfile(os.path.join(folder, f), os.path.join(target, f))
        return {"wall_s": wall, "compile_s": sum(cells.values()), "cells": cells}

    timing = {"command": "python -m experiments.evaluate " + " ".join(["--out", "DIR", *extra]),
              "machine": f"{platform.machine()}, {os.cpu_count()} cores ({cpu_model()})",
              "runs": cold_and_warm(lambda folder: [*COMMAND, "--out", folder, *extra], measure,
                                    prefix="ldh_jax_main_job_")}
    atomic_write_json(os.path.join(out, "timing.json"), timing)
    return timing


def main_job_markdown(timing: dict) -> str:
    """The README lines of a ``timing.json``: both runs' wall clocks and their compilation per cell."""
    first, second = timing["runs"]["first"], timing["runs"]["second"]
    lines = [f"Measured on {timing['machine']} (`python -m experiments.bench.main_job`):", "",
             "| run | wall clock [s] | compiling [s] |", "|---|---|---|",
             f"| first (empty compilation cache) | {first['wall_s']:.0f} | {first['compile_s']:.0f} |",
             f"| second (the cache the first filled) | {second['wall_s']:.0f} | {second['compile_s']:.0f} |", "",
             "<details><summary>compilation seconds per cell</summary>", "",
             "| cell | first run | second run |", "|---|---|---|"]
    for cell in first["cells"]:
        if "/rollout/" in cell:  # closed-loop cells do not time their compilation apart
            continue
        lines.append(f"| {cell} | {first['cells'][cell]:.1f} | {second['cells'].get(cell, float('nan')):.1f} |")
    lines += ["", "The closed-loop (POLICY) cells do not time their compilation apart; it is in the wall clock.",
              "", "</details>"]
    return "\n".join(lines) + "\n"


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.bench.main_job", description=__doc__.split("\n")[0])
    ap.add_argument("--out", metavar="DIR", required=True, help="folder for first/, second/ and timing.json")
    ap.add_argument("extra", nargs="*", help="flags passed on to experiments.evaluate (after --)")
    a = ap.parse_args(argv)
    if os.path.exists(a.out) and not os.path.isdir(a.out):
        raise InputError(None, "--out", f"{a.out} is not a folder")
    run(a.out, a.extra)
    print(f"wrote {os.path.join(a.out, 'timing.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
