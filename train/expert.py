"""Run the centralized expert on instance files.

``python -m train.expert MAPS... --out DIR`` (files, or folders of ``*.yaml``) writes
``DIR/solutions/<map>.yaml`` for every kept map (validated, foundation solution format)
and ``DIR/results.csv`` (kept/dropped and why, retries, cost, duration, seconds). A rerun
into the same DIR (same settings) solves only the maps it has no row for yet.
Bad input: one line naming the file and field, exit code 2.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import glob
import os
import sys

from tqdm import tqdm

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.core.fileio import deferred_interrupt
from ldh_jax.expert import ExpertConfig, ExpertResult, solve_expert
from ldh_jax.instances.problem import Instance, load_instance
from ldh_jax.core.settings import guard_settings
from ldh_jax.instances.results import read_results, write_results
from ldh_jax.instances.solution import save_solution


def expand_paths(paths: list[str]) -> list[str]:
    out = []
    for p in paths:
        if os.path.isdir(p):
            found = sorted(glob.glob(os.path.join(p, "*.yaml")))
            if not found:
                raise InputError(p, None, "folder holds no *.yaml instance files")
            out.extend(found)
        else:
            out.append(p)
    return out


def result_row(inst: Instance, res: ExpertResult, solution_path: str) -> dict:
    sol = res.solution
    return {
        "map": inst.name, "n_robots": inst.num_robots, "variant": "EXPERT", "planner": "expert", "seed": "",
        "success": res.kept, "reason": res.reason, "iterations": res.makespan_steps, "nodes": "",
        "wall_time": res.seconds, "cost": sol.computed_cost if sol else "", "makespan": sol.makespan if sol else "",
        "solution": solution_path, "status": res.status, "retries": res.retries, "cbs_seconds": res.cbs_seconds,
    }


def _typed(row: dict) -> dict:
    """A row read back from results.csv, with the types :func:`result_row` gives."""
    return {**row, "success": row["success"] == "1", "wall_time": float(row["wall_time"]),
            "retries": int(row["retries"] or 0)}


def run_expert(instances: list[Instance], out_dir: str, config: ExpertConfig, progress: bool = True) -> list[dict]:
    """Solve every instance; write solutions and results.csv under ``out_dir``; return the rows.

    A rerun into the same folder resumes: maps that already have a row in its results.csv
    are not solved again (a row is written as soon as its map is done, after its solution).
    The rows stay in the order of ``instances``.
    """
    path = os.path.join(out_dir, "results.csv")
    order = {inst.name: k for k, inst in enumerate(instances)}
    rows = [_typed(r) for r in read_results(path) if r["map"] in order] if os.path.exists(path) else []
    done = {r["map"] for r in rows}
    todo = [inst for inst in instances if inst.name not in done]
    bar = tqdm(todo, desc="expert", unit="map", disable=not progress, total=len(instances), initial=len(done))
    for inst in bar:
        res = solve_expert(inst, config)
        rel = ""
        with deferred_interrupt():  # the solution and the row that names it, both or neither
            if res.kept:
                rel = os.path.join("solutions", inst.name + ".yaml")
                save_solution(res.solution, os.path.join(out_dir, rel))
            rows.append(result_row(inst, res, rel))
            rows.sort(key=lambda r: order[r["map"]])
            write_results(path, rows)
        bar.set_postfix(kept=sum(r["success"] for r in rows), dropped=sum(not r["success"] for r in rows))
    return rows


def summary(rows: list[dict]) -> str:
    kept = sum(r["success"] for r in rows)
    retried = sum(1 for r in rows if r["success"] and r["retries"])
    reasons = collections.Counter(r["reason"].split(":")[0] for r in rows if not r["success"])
    secs = [r["wall_time"] for r in rows]
    text = (f"kept {kept}/{len(rows)} ({100 * kept / max(1, len(rows)):.1f}%), retried {retried}, "
            f"dropped {len(rows) - kept}; {sum(secs) / max(1, len(secs)):.2f} s per map")
    if reasons:
        text += "; dropped because: " + ", ".join(f"{k} x{v}" for k, v in reasons.most_common())
    return text


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m train.expert", description=__doc__.split("\n")[0])
    ap.add_argument("maps", nargs="+", help="instance files or folders of *.yaml")
    ap.add_argument("--out", metavar="DIR", required=True,
                    help="output folder (solutions, results.csv); a rerun into it resumes")
    ap.add_argument("--step-time", type=float, default=ExpertConfig.step_time, help="seconds per discrete step")
    ap.add_argument("--time-limit", type=float, default=ExpertConfig.cbs_time_limit, help="CBS seconds per map")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if args.step_time <= 0 or args.time_limit <= 0:
        raise InputError(None, "--step-time" if args.step_time <= 0 else "--time-limit", "must be positive")
    instances = [load_instance(p) for p in expand_paths(args.maps)]
    config = dataclasses.replace(ExpertConfig(), step_time=args.step_time, cbs_time_limit=args.time_limit)
    os.makedirs(args.out, exist_ok=True)
    guard_settings(args.out, {"step_time": args.step_time, "time_limit": args.time_limit}, "expert results")
    rows = run_expert(instances, args.out, config, progress=not args.no_progress)
    print(summary(rows))
    print(f"wrote {os.path.join(args.out, 'results.csv')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
