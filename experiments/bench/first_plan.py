"""The README's first plan, timed twice: with an empty compilation cache, then with the one the first run filled.

``python -m experiments.bench.first_plan --out docs/results/first_plan``

Runs the README's first-plan command (:data:`COMMAND`, one example map with the shipped
heads) in a fresh process, from the repository's root, into a new folder, with
``LDH_JAX_COMPILE_CACHE`` pointing at a new, empty folder: that run compiles every kernel,
as a newcomer's first run does. Then runs it once more, into another new folder, with the
cache the first run filled. Writes ``OUT/timing.json``: the command, each run's wall clock
(process start to exit) with its compilation seconds and whether it solved the map, and the
machine (CPU count, platform, Python and JAX versions, the load average at the start: other work
on the machine slows both runs).
"""

from __future__ import annotations

import argparse
import csv
import os
import sys

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.core.fileio import atomic_write_json
from ldh_jax.core.machine import machine

from experiments.bench.cold_warm import cold_and_warm

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the README's commands run from here
# The README's first plan; DIR is the output folder, a new one for each run (a rerun into a folder resumes).
COMMAND = ("python -m ldh_jax.plan examples/swap2_double_integrator.yaml --variant BOTH+ --time-limit 10"
           " --out DIR")


def _argv(out: str) -> list[str]:
    words = COMMAND.split()
    assert words[:2] == ["python", "-m"] and words[-1] == "DIR"
    return [sys.executable, *words[1:-1], out]


def _outcome(results_csv: str) -> dict:
    with open(results_csv) as fh:
        row = next(csv.DictReader(fh))
    return {"solved": row["success"] == "1", "iterations": int(row["iterations"]),
            "compile_s": float(row["compile_seconds"] or 0.0)}


def run(out: str) -> dict:
    def measure(name: str, folder: str, wall: float) -> dict:
        print(f"{name} run: {wall:.1f} s", flush=True)
        return {"wall_s": wall, **_outcome(os.path.join(folder, "results.csv"))}

    timing = {"command": COMMAND, "machine": machine(),
              "runs": cold_and_warm(_argv, measure, cwd=ROOT, prefix="ldh_jax_first_plan_")}
    atomic_write_json(os.path.join(out, "timing.json"), timing)
    return timing


def first_plan_markdown(timing: dict) -> str:
    """The README lines of a ``timing.json``: both runs' wall clocks, on the machine it names."""
    m, runs = timing["machine"], timing["runs"]
    solved = lambda r: "solved" if r["solved"] else "not solved"  # noqa: E731
    model = f" ({m['cpu_model']})" if "cpu_model" in m else ""
    lines = [f"Measured on {m['machine']}, {m['cpu_count']} cores{model}, jax {m['jax']}, load average"
             f" {m['load_average']:.1f} at the start (`python -m experiments.bench.first_plan --out"
             " docs/results/first_plan`), from process start to exit:", "",
             "| run | wall clock [s] | compiling [s] | map |", "|---|---|---|---|"]
    labels = {"first": "first (empty compilation cache)", "second": "second (the cache the first filled)"}
    for name, label in labels.items():
        r = runs[name]
        lines.append(f"| {label} | {r['wall_s']:.0f} | {r['compile_s']:.0f} | {solved(r)} |")
    return "\n".join(lines) + "\n"


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.bench.first_plan", description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, metavar="DIR", help="folder for timing.json (e.g. docs/results/first_plan)")
    a = ap.parse_args(argv)
    if os.path.exists(a.out) and not os.path.isdir(a.out):
        raise InputError(None, "--out", f"{a.out} is not a folder")
    run(a.out)
    print(f"wrote {os.path.join(a.out, 'timing.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
