"""Plan many instance files in one batched call.

``python -m ldh_jax.plan MAPS... --variant NONE --time-limit 60 --batch 100 --seed 0 --out DIR``

MAPS are instance files or folders of them (``*.yaml``). Maps with different robot
counts go into separate batches of at most ``--batch`` maps. ``--time-limit S`` gives each
map S seconds of its own share of the machine (``map_seconds``: per chunk, the chunk's
time over the maps live in it), so a map alone and a map in a batch of 100 get the same
budget; ``--batch-time-limit`` bounds each batched call's wall clock instead. Compilation
is timed apart (``compile_seconds``). ``--max-iterations`` gives results that are identical
for a seed on any batch size and device count; time budgets depend on the machine.

Writes ``DIR/solutions/<map>.yaml`` (each validated before it is written),
``DIR/results.csv`` (one row per map) and ``DIR/summary.json``, both updated as each map
finishes. A rerun with the same arguments skips the maps that already have rows (the
settings are kept in ``DIR/settings.json``; changed settings are refused), so after
Ctrl-C the same command resumes. Exits 0 even when maps stay unsolved (130 when
interrupted); bad input prints one line and exits 2.

``--devices N`` shards each batch's maps over N local devices (default: all). Launched as
several processes (Slurm ``srun``, Open MPI, or ``JAX_COORDINATOR_ADDRESS`` /
``JAX_NUM_PROCESSES`` / ``JAX_PROCESS_ID`` by hand), process p plans every P-th map and
writes ``results.<p>.csv`` and ``summary.<p>.json``; ``python -m ldh_jax.merge DIR`` joins
them into ``results.csv`` and ``summary.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import os
import sys
import time
from typing import Callable, Optional, Sequence

import jax

from ldh_jax.core import compile_cache, distributed
from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.core.fileio import atomic_write_text, deferred_interrupt, safe_load_yaml
from ldh_jax.planner.heuristics import EXTENDED_DEFAULTS
from ldh_jax.planner import (
    EXTENDED_VARIANTS, NN_SEARCHES, VARIANTS, EngineConfig, MapResult, PlannerConfig, PlanOptions, analytic_heuristics, bind_variant, plan_instances,
)
from ldh_jax.instances.problem import Instance, load_instance
from ldh_jax.core.settings import guard_settings
from ldh_jax.instances.results import read_results, write_results
from ldh_jax.instances.solution import save_solution
from ldh_jax.exact.validator import validate

def learned_heuristics(steer: Optional[str] = None, distance: Optional[str] = None) -> tuple:
    """The shipped heads (or the checkpoints named) as (steer_fn, distance_fn)."""
    from ldh_jax.learned import checkpoints as heads

    return heads.load_steer(steer), heads.load_distance(distance)


# --heuristics NAME -> (steer, distance checkpoints) -> (steer_fn, distance_fn).
HEURISTICS: dict[str, Callable[..., tuple]] = {"learned": learned_heuristics,
                                               "analytic": lambda steer=None, distance=None: analytic_heuristics()}


def find_maps(paths: list[str], log: Callable[[str], None] = lambda line: print(line, file=sys.stderr)) -> list[str]:
    """The instance files among ``paths`` (files, or folders of ``*.yaml``/``*.yml``).

    A file named on the command line is read as an instance whatever it holds (a bad one is an
    error). In a folder, a YAML file whose document is not an instance (no ``environment`` and
    ``robots``: a solution, a config) is skipped with one line saying so; a broken instance is still
    an error.
    """
    files: list[str] = []
    for p in paths:
        if not os.path.isdir(p):
            files.append(p)
            continue
        found = sorted(glob.glob(os.path.join(p, "*.yaml")) + glob.glob(os.path.join(p, "*.yml")))
        kept = []
        for f in found:
            why = not_an_instance(f)
            if why:
                log(f"skipping {f}: {why}")
            else:
                kept.append(f)
        if not kept:
            raise InputError(p, None, "folder holds no instance files (*.yaml with environment and robots)")
        files += kept
    return files


def not_an_instance(path: str) -> str:
    """Why the YAML file at ``path`` is not an instance file ('' when it looks like one, or cannot be read:
    reading it as an instance then says what is wrong)."""
    try:
        with open(path, encoding="utf-8") as fh:
            doc = safe_load_yaml(fh)
    except Exception:  # unreadable or malformed: the instance reader reports it, naming the file
        return ""
    if isinstance(doc, dict) and ("environment" in doc or "robots" in doc):
        return ""
    if isinstance(doc, dict) and ("result" in doc or "cost" in doc):
        return "a solution file, not an instance"
    return "not an instance file (no environment and robots)"


def result_rows(instances: Sequence[Instance], results: Sequence[MapResult], sol_dir: str, out: str, *,
                variant: str, seed: int, planner: str = "joint", export: Optional[str] = None) -> list[dict]:
    """Validate each solution, write the valid ones to ``sol_dir/<map>.yaml``, return CSV rows.

    Rows carry :data:`ldh_jax.instances.results.RESULT_FIELDS`; ``solution`` is relative to ``out``.
    A solution that fails validation (never expected) is not written; its row says why. With
    ``export="dbcbs"`` each valid solution is also written on db-CBS's fixed step, settled on every
    robot's goal (:mod:`ldh_jax.exact.export`), to ``out/dbcbs/<map>.yaml``, validated again; the row's
    ``export`` column holds that path, or why it could not be written.
    """
    rows = []
    for inst, r in zip(instances, results):
        row = dict(map=r.name, n_robots=r.n_robots, variant=variant, planner=planner, seed=seed,
                   success=False, reason=r.reason, iterations=r.iterations, map_seconds=r.map_seconds, nodes=r.nodes,
                   wall_time=r.wall_time, compile_seconds=r.compile_seconds, cost="", makespan="", solution="",
                   solution_iteration="", first_rollout=r.first_rollout)
        if r.solution is not None:
            sol = dataclasses.replace(r.solution, meta={**r.solution.meta, "variant": variant})
            report = validate(inst, sol)
            if report.valid:
                path = os.path.join(sol_dir, f"{r.name}.yaml")
                save_solution(sol, path)
                row.update(success=True, cost=r.cost, makespan=r.makespan, solution=os.path.relpath(path, out),
                           solution_iteration=r.solution_iteration)
                if export == "dbcbs":
                    row["export"] = _export_dbcbs(inst, sol, os.path.join(out, "dbcbs", f"{r.name}.yaml"), out)
            else:
                row.update(reason=f"invalid: {report.errors[0]}")
        rows.append(row)
    return rows


def _export_dbcbs(inst: Instance, sol, path: str, out: str) -> str:
    """Write ``sol`` on db-CBS's step to ``path``; return the path relative to ``out``, or why not."""
    from ldh_jax.exact.export import ExportError, fixed_step

    try:
        fixed = fixed_step(inst, sol)
    except ExportError as err:
        return f"failed: {err}"
    save_solution(fixed, path)
    return os.path.relpath(path, out)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m ldh_jax.plan", description=__doc__.split("\n")[0])
    ap.add_argument("maps", nargs="+", help="instance files or folders of them")
    ap.add_argument("--variant", default="BOTH+", choices=VARIANTS + EXTENDED_VARIANTS,
                    help="the paper's NONE STEER DISTANCE BOTH, or the project's STEER+ BOTH+: the same with policy "
                         "extensions (default BOTH+, which binds the safety layer, guidance and perturbations unless "
                         "turned off below)")
    ap.add_argument("--extend-steps", type=int, default=0,
                    help="L: an H_s pick rolls the policy out for up to L steps of 0.1 s (0: the paper's one edge; "
                         "STEER+/BOTH+ take 30 when 0)")
    ap.add_argument("--truncate", default="off", choices=("off", "on"),
                    help="a rejected edge keeps its longest valid prefix (at least dt_min) instead of nothing")
    ap.add_argument("--heuristics", default="learned", choices=sorted(HEURISTICS),
                    help="heuristics bound to STEER/DISTANCE/BOTH (learned: the shipped heads, or --steer/--distance; "
                         "analytic: a PD steer and the metric distance, in the same slots)")
    ap.add_argument("--steer", default=None, help="steer checkpoint for --heuristics learned (default: shipped)")
    ap.add_argument("--distance", default=None, help="distance checkpoint for --heuristics learned (default: shipped)")
    ap.add_argument("--safety", default=None, choices=("on", "off"),
                    help="put H_s behind the safety layer (ldh_jax.learned.safety); every edge is still checked exactly "
                         "(default: on for STEER+/BOTH+, off for the paper's variants)")
    ap.add_argument("--guidance", default=None, choices=("on", "off"),
                    help="STEER+/BOTH+: goal extensions steer each robot toward waypoints on its own shortest path "
                         "(ldh_jax.learned.guidance; default on for STEER+/BOTH+; the paper's variants have no "
                         "extensions to guide)")
    ap.add_argument("--perturb", default=None, choices=("on", "off"),
                    help="STEER+/BOTH+: a goal target at a node whose goal rollout the tree holds sends some robots "
                         "near the stuck ones to random spots nearby instead of drawing ApproxSteer's random edge "
                         "(PlannerConfig.perturb; default on for STEER+/BOTH+)")
    ap.add_argument("--time-limit", type=float, default=60.0,
                    help="seconds of its own share of the machine per map (map_seconds; 0: none); machine-dependent")
    ap.add_argument("--batch-time-limit", type=float, default=0.0,
                    help="seconds of wall clock per batched call, compilation included (0: none)")
    ap.add_argument("--max-iterations", type=int, default=None,
                    help="expansions per map (results identical for a seed on any batch or device count)")
    ap.add_argument("--batch", type=int, default=100, help="maps per batch")
    ap.add_argument("--capacity", type=int, default=PlannerConfig.capacity, help="tree nodes per map")
    ap.add_argument("--memory-limit-gb", type=float, default=EngineConfig.memory_limit_gb,
                    help="refuse a batch whose estimated footprint exceeds this (default: half of this machine's "
                         "memory, or of the accelerator's)")
    ap.add_argument("--seed", type=int, default=0, help="planner RNG seed")
    ap.add_argument("--devices", type=int, default=None, help="local devices to shard maps over (default: all)")
    ap.add_argument("--nn", default=None, choices=NN_SEARCHES,
                    help="nearest-node search: the brute-force scan or the search of several steps at once (ahead); "
                         "same plans (default: per backend)")
    ap.add_argument("--export", default="off", choices=("off", "dbcbs"),
                    help="dbcbs: also write each solution on db-CBS's fixed 0.1 s step, every robot settled on its "
                         "goal (DIR/dbcbs/<map>.yaml, validated), for db-CBS's checker and visualizer; ApproxSteer's "
                         "edges then last 0.1 s, as the policy's steps do (ldh_jax.exact.export)")
    ap.add_argument("--out", required=True, metavar="DIR", help="output folder (a rerun resumes)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    compile_cache.add_argument(ap)
    return ap


# Arguments that decide what a finished row holds: a rerun into the same folder must repeat them.
SETTINGS = ("variant", "heuristics", "steer", "distance", "safety", "seed", "time_limit", "batch_time_limit",
            "max_iterations", "capacity", "extend_steps", "truncate", "guidance", "perturb", "export")
# What a folder written before a setting existed holds for it.
OLDER_SETTINGS = {"guidance": "off", "perturb": "off", "export": "off"}


def run(args: argparse.Namespace, heuristics: Optional[tuple] = None) -> dict:
    """Plan, validate and write everything; returns the summary. Raises InputError.

    Rows already in the output folder (same settings) are kept and their maps skipped;
    each finished map's solution, row and the summary are written as it finishes.
    """
    for flag, value, low in (("--batch", args.batch, 1), ("--capacity", args.capacity, 16),
                             ("--max-iterations", args.max_iterations, 1), ("--extend-steps", args.extend_steps, 0)):
        if value is not None and value < low:
            raise InputError(None, flag, f"must be >= {low}, got {value}")
    check_devices(args.devices)
    for flag, value in (("--time-limit", args.time_limit), ("--batch-time-limit", args.batch_time_limit)):
        if value < 0:
            raise InputError(None, flag, f"must be >= 0, got {value}")
    extended = args.variant in EXTENDED_VARIANTS
    for flag in ("safety", "guidance", "perturb"):  # unset: the variant's own (bind_variant's defaults)
        if getattr(args, flag) is None:
            setattr(args, flag, "on" if extended and EXTENDED_DEFAULTS[flag] else "off")
    for flag in ("guidance", "perturb"):
        if getattr(args, flag) == "on" and not extended:
            raise InputError(None, f"--{flag}", f"works on policy extensions: it needs STEER+ or BOTH+, not {args.variant}")
    if args.variant != "NONE" and heuristics is None:
        heuristics = HEURISTICS[args.heuristics](args.steer, args.distance)
    steer_fn, distance_fn = heuristics or (None, None)
    files = find_maps(args.maps)
    instances = [load_instance(f) for f in files]
    seen: dict[str, str] = {}
    for f, inst in zip(files, instances):
        if inst.name in seen:
            raise InputError(f, None, f"map name {inst.name!r} repeats {seen[inst.name]} (solutions would collide)")
        seen[inst.name] = f
    instances = [instances[i] for i in distributed.host_slice(len(instances))]  # this process's share
    if heuristics is not None:  # robots unlike those the heads were trained on: said once, and planned all the same
        from ldh_jax.learned.checkpoints import outside_training

        for line in outside_training(instances, {"steer": steer_fn, "distance": distance_fn}):
            print(line, file=sys.stderr)
    config = PlannerConfig(capacity=args.capacity, extend_steps=args.extend_steps, truncate=args.truncate == "on")
    if args.export == "dbcbs":
        from ldh_jax.exact.export import DBCBS_DT

        if args.truncate == "on":
            raise InputError(None, "--export", "a db-CBS export needs edges of one length: it cannot go with --truncate on")
        config = config.replace(dt_min=DBCBS_DT, dt_max=DBCBS_DT, policy_dt=DBCBS_DT)
    binding = bind_variant(args.variant, config, steer_fn, distance_fn, safety=args.safety == "on",
                           guidance=args.guidance == "on", perturb=args.perturb == "on")
    try:
        binding.config.check()
    except ValueError as err:  # e.g. a capacity below the longest policy extension
        flag = "--capacity" if "capacity" in str(err) else "--variant"
        raise InputError(None, flag, str(err)) from None
    try:  # fail now, not after the planning
        os.makedirs(os.path.join(args.out, "solutions"), exist_ok=True)
    except OSError as err:
        raise InputError(None, "--out", f"cannot create {args.out} ({err.strerror})") from None
    guard_settings(args.out, {k: getattr(args, k) for k in SETTINGS}, older=OLDER_SETTINGS)
    part = distributed.part_suffix()
    results_path = os.path.join(args.out, f"results{part}.csv")
    order = {inst.name: i for i, inst in enumerate(instances)}
    rows = read_results(results_path) if os.path.exists(results_path) else []
    done = {r["map"] for r in rows}
    todo = [inst for inst in instances if inst.name not in done]
    if done:  # before any compilation or progress bar: the first line a rerun prints
        print(f"resuming: {len(done)} of {len(instances)} maps kept from an earlier run in {results_path}"
              f" ({len(todo)} to plan)", file=sys.stderr, flush=True)

    t0 = time.perf_counter()

    def save(rows: list[dict]) -> dict:
        rows.sort(key=lambda r: order.get(r["map"], len(order)))
        summary = {
            "variant": args.variant, "seed": args.seed, **row_counts(rows), "resumed": len(done),
            "time_limit": args.time_limit or None, "batch_time_limit": args.batch_time_limit or None,
            "max_iterations": args.max_iterations, "batch": args.batch, "capacity": args.capacity,
            "heuristics": args.heuristics, "wall_time": time.perf_counter() - t0,
            "map_seconds": sum(float(r["map_seconds"] or 0) for r in rows),
            "device": str(jax.local_devices()[0].device_kind), "devices": args.devices or jax.local_device_count(),
            "process": jax.process_index(), "processes": jax.process_count(),
        }
        write_results(results_path, rows)
        atomic_write_text(os.path.join(args.out, f"summary{part}.json"), json.dumps(summary, indent=2) + "\n")
        return summary

    def finished(i: int, result: MapResult) -> None:
        with deferred_interrupt():  # the solution file, its row and the summary, all or none
            rows.extend(result_rows([todo[i]], [result], os.path.join(args.out, "solutions"), args.out,
                                    variant=args.variant, seed=args.seed, export=None if args.export == "off" else
                                    args.export))
            save(rows)

    options = PlanOptions(seed=args.seed, time_limit=args.time_limit or None,
                          batch_time_limit=args.batch_time_limit or None, max_iterations=args.max_iterations,
                          batch=args.batch, progress=not args.no_progress, keep_trees=False,
                          engine=EngineConfig(memory_limit_gb=args.memory_limit_gb, devices=args.devices, nn=args.nn))
    if todo:
        plan_instances(todo, binding.config, options, steer_fn=binding.steer_fn, distance_fn=binding.distance_fn,
                       on_result=finished)
    with deferred_interrupt():
        return save(rows)


def row_counts(rows: Sequence[dict]) -> dict:
    """maps, solved, unsolved and per-robot-count tallies of result rows (dicts or CSV rows)."""
    n_of = [int(r["n_robots"]) for r in rows]
    ok = [str(r["success"]) in ("True", "1") for r in rows]
    solved = sum(ok)
    return {
        "maps": len(rows), "solved": solved, "unsolved": len(rows) - solved,
        "by_robots": {str(n): {"maps": n_of.count(n), "solved": sum(o for o, m in zip(ok, n_of) if m == n)}
                      for n in sorted(set(n_of))},
    }


def check_devices(devices: Optional[int]) -> None:
    """Raise InputError unless ``devices`` is None or within the local device count."""
    if devices is not None and not 1 <= devices <= jax.local_device_count():
        raise InputError(None, "--devices", f"must lie in [1, {jax.local_device_count()}] "
                                            f"(local {jax.local_devices()[0].platform} devices), got {devices}")


@cli_main()
def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    compile_cache.configure(args.compile_cache)
    distributed.initialize()  # several processes: before any backend starts
    part = distributed.part_suffix()
    try:
        summary = run(args)
    except KeyboardInterrupt:
        print(f"interrupted: every finished map is in {os.path.join(args.out, f'results{part}.csv')}; "
              "rerun the same command to resume", file=sys.stderr)
        return 130
    resumed = f" ({summary['resumed']} from an earlier run)" if summary["resumed"] else ""
    print(f"solved {summary['solved']}/{summary['maps']} maps{resumed} ({args.variant}, seed {args.seed}) "
          f"in {summary['wall_time']:.1f} s; results in {os.path.join(args.out, f'results{part}.csv')}"
          + (f" (process {jax.process_index()} of {jax.process_count()}: join with python -m ldh_jax.merge "
             f"{args.out})" if part else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
