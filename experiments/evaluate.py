"""Batch evaluation: variants x configs x maps, resumable, with tables and the paper's Fig. 3.

``python -m experiments.evaluate --protocol cpu --out runs/eval_cpu`` (or ``--protocol paper``,
or the flags alone: ``--robots 4 8 --density 0.1 0.2 --maps 100 --time-limit 600``)

Each (planner, config, variant) cell plans all its maps in one batched call. Every map gets
``--time-limit`` seconds of its own share of the machine (``map_seconds``: per chunk, the
chunk's time over the maps live in it; compilation apart), so a map's budget does not
depend on the batch it shares; an OMPL map runs alone in its worker process for the same
time. Time budgets depend on the machine; ``--max-iterations`` budgets do not. Every
solution is validated before it is written, and each cell's rows go to
``OUT/cells/<planner>_<config>_<variant>.csv``; while a planner cell runs, each map's row goes
to the cell's ``.partial.csv`` as the map finishes. A rerun skips cells whose file exists and
plans only the maps a partial cell lacks, so an interrupted evaluation resumes where it
stopped, its first line says what it kept, and changed settings are refused. At the end
``OUT/results.csv``, ``OUT/summary.md`` and ``OUT/fig3.png`` are (re)built from all cells,
and the summary table is printed; ``python -m experiments.claims OUT`` sets them beside the
paper's claims.

Protocols (explicit flags override them): ``paper`` is the paper's evaluation, 4, 8 and 16
robots x 10% and 20% obstacles, 100 maps per configuration, 600 s per map, all four
variants, and the sequential planner (NONE, BOTH) and the OMPL peers on the same maps with
the same budget at 4 robots. ``cpu`` is the same design sized for a 2-core CPU, with 32 robots
added, 25 maps per configuration and 8 s per map, and beside it the crowds (64 robots on the
paper's 8 m maps, and 128 robots on 16 m maps with 10 maps each; both placements, one map per batch) and
db-CBS-style random-box maps with db-CBS's robot (2, 4 and 8 robots on 5 m, 16 on 10 m, free
placement). Both protocols add BOTH-analytic, the trivial control (BOTH's mixing with the analytic
heads), and the project's own cells, each beside the PD controller in the learned heads' slot
(``-analytic``: PD toward the same waypoints behind the same layer, the metric as H_d):
BOTH+-safe-guided-perturb (what ``ldh_jax.plan --variant BOTH+`` binds) and POLICY-safe-guided
(the steer head alone in closed loop on the same maps). The project's cells of every
configuration run first, the paper's after them. A time column is each map's own share
(``map_seconds``) in every cell: its chunks' time less compilation, and its host work (guidance
fields, reading its tree back) included; a POLICY cell counts the same way.

Maps come from ``--seed`` (default :data:`ldh_jax.generate.EVAL_SEED`, a stream no training set
draws from); the planner's RNG uses the same seed. ``--placement cells free`` adds, beside each
configuration of cell-centre maps, one whose starts and goals lie anywhere in free space
(:mod:`ldh_jax.generate`; config ``n4_d10_free``).
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import os
import sys
import time

from ldh_jax.core import compile_cache
from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.core.fileio import atomic_write_text
from ldh_jax.generate import EVAL_SEED, PLACEMENTS, generate_maps
from ldh_jax.instances.problem import Instance, save_instance
from ldh_jax.core.settings import guard_settings
from ldh_jax.instances.results import read_results, write_results
from ldh_jax.planner.config import NN_SEARCHES

from experiments import report
from experiments.cells import (BASELINES, EXPERT, EXTENDED, PLANNERS, POLICY, VARIANTS, EvalConfig,
                               MapSet, parse_variant, partial_path, run_baseline_cell, run_expert_cell,
                               run_planner_cell, run_policy_cell)



# Presets of --protocol; explicit flags override their fields.
# Beside the paper's variants: the trivial control, the project's BOTH+ and the steer policy alone.
SIDE_CELLS = dict(sequential=("NONE", "BOTH"), baselines=tuple(BASELINES), side_robots=(4,),
                  variants=VARIANTS + ("BOTH-analytic", "POLICY-safe") + ("BOTH+-safe-guided-perturb",
                                       "BOTH+-analytic-safe-guided-perturb", "POLICY-safe-guided",
                                       "POLICY-analytic-safe-guided"))
# The classical controller in the learned heads' slot beside every cell of the project's (PD toward the same
# waypoints behind the same layer, the metric as H_d), so each number shows what learning adds.
PLUS_CELLS = ("BOTH+-safe-guided-perturb", "BOTH+-analytic-safe-guided-perturb", "POLICY-safe-guided",
              "POLICY-analytic-safe-guided")
# Crowds (64 robots on the paper's 8 m maps, 128 on 16 m maps) and db-CBS-style random boxes with db-CBS's robot
# run the project's cells and their controls; the paper's variants stop at 32 robots.
CROWDS = tuple(MapSet(64, d, p, variants=PLUS_CELLS, batch=1) for d in (0.1, 0.2) for p in PLACEMENTS) + tuple(
    MapSet(128, d, p, size=16, maps=10, variants=PLUS_CELLS, batch=1) for d in (0.1, 0.2) for p in PLACEMENTS)
BOXES = tuple(MapSet(n, 0.1, "free", "boxes", size, robot_type="double_integrator_0",
                     variants=("BOTH",) + PLUS_CELLS + (EXPERT,)) for n, size in ((2, 5.0), (4, 5.0), (8, 5.0), (16, 10.0)))
PROTOCOLS: dict[str, dict] = {
    "paper": dict(robots=(4, 8, 16), densities=(0.1, 0.2), maps=100, time_limit=600.0, **SIDE_CELLS),
    "cpu": dict(robots=(4, 8, 16, 32), densities=(0.1, 0.2), maps=25, time_limit=8.0, extra=CROWDS + BOXES,
                **SIDE_CELLS),
}


def ompl_installed() -> bool:
    from experiments.baselines import ompl

    try:
        ompl.require_ompl()
    except ImportError:
        return False
    return True


def cell_path(out: str, planner: str, cfg: str, variant: str) -> str:
    return os.path.join(out, "cells", f"{planner}_{cfg}_{variant}.csv")


def parse_config(name: str, **fields) -> MapSet:
    """The :class:`MapSet` a configuration name stands for (:func:`config_name`'s inverse): ``n64_d10``,
    ``n8_b10_free``, ``n128_d20_w16``; ``fields`` set the rest (maps, robot_type, ...). InputError on a bad name."""
    import re

    m = re.fullmatch(r"n(\d+)_([db])(\d\d)(?:_w([0-9.]+))?(_free)?", name)
    if not m:
        raise InputError(None, "configuration", f"cannot read {name!r} (e.g. n16_d20, n64_d10_free, n8_b10_free, "
                                                 "n128_d10_w16)")
    robots, kind, density, width, free = m.groups()
    obstacles = "cells" if kind == "d" else "boxes"
    size = None if width is None else (int(float(width)) if obstacles == "cells" else float(width))
    if obstacles == "boxes":
        fields.setdefault("robot_type", "double_integrator_0")
    return MapSet(int(robots), int(density) / 100, "free" if free else "cells", obstacles, size, **fields)


def maps_for(cfg: EvalConfig, out: str, spec: MapSet) -> tuple[list[Instance], list[str]]:
    """The config's maps, generated from the seed and written once to OUT/maps/<config>/."""
    directory = os.path.join(out, "maps", spec.name)
    insts = generate_maps(spec.robots, spec.density, spec.maps or cfg.maps, cfg.seed, robot_type=spec.robot_type,
                          placement=spec.placement, obstacles=spec.obstacles, size=spec.size)
    paths = []
    for inst in insts:
        path = os.path.join(directory, inst.name + ".yaml")
        if not os.path.exists(path):
            save_instance(inst, path)
        paths.append(path)
    return insts, paths


def cells_of(cfg: EvalConfig, spec: MapSet) -> list[tuple[str, str]]:
    """The (planner, variant) cells of a configuration, in run order."""
    n = spec.robots
    variants = cfg.variants if spec.variants is None else spec.variants
    cells = [("expert" if v == EXPERT else "rollout" if v.split("-")[0] == POLICY else cfg.planner, v)
             for v in variants]
    if spec.variants is None and (cfg.side_robots is None or n in cfg.side_robots):
        cells += [("sequential", v) for v in cfg.sequential if ("sequential", v) not in cells]
        cells += [("ompl", b) for b in cfg.baselines]
    return cells


def evaluate(cfg: EvalConfig, out: str, progress: bool = True, log=print, heads=None,
             report_only: bool = False) -> list[dict]:
    """Run every missing cell, then rebuild the merged outputs. Returns all rows.

    ``heads`` = (steer_fn, distance_fn) overrides the checkpoints named in ``cfg``. ``report_only``: run
    nothing, only rebuild the outputs from the cells in the folder.
    """
    if report_only:
        rows = folder_rows(out)
        if not rows:
            raise InputError(out, None, "holds no finished cells to report")
        write_outputs(rows, out, budget_line(cfg))
        return rows
    if cfg.planner not in PLANNERS:
        raise InputError(None, "--planner", f"unknown planner {cfg.planner!r} (known: {', '.join(PLANNERS)})")
    if cfg.baselines and not cfg.time_limit:
        raise InputError(None, "--baselines", "the OMPL peers need a --time-limit (they have no iteration budget)")
    for v in cfg.variants + cfg.sequential + tuple(v for spec in cfg.extra for v in spec.variants or ()):
        if v != EXPERT:
            parse_variant(v)
    for b in cfg.baselines:
        if b not in BASELINES:
            raise InputError(None, "--baselines", f"unknown baseline {b!r} (known: {', '.join(BASELINES)})")
    if cfg.baselines:
        from experiments.baselines import ompl

        ompl.require_ompl()
    check_settings(cfg, out)
    kept = folder_rows(out)
    partial = sorted(glob.glob(os.path.join(out, "cells", "*.partial.csv")))
    if kept or partial:  # the first line of a rerun
        log(f"resuming: {len(kept)} rows of finished cells and {sum(len(read_results(p)) for p in partial)} of "
            f"unfinished ones kept from an earlier run in {out}")
    import jax

    from ldh_jax.core import distributed

    procs, me = jax.process_count(), jax.process_index()
    cache: dict = {} if heads is None else {"heads": heads}
    all_rows: list[dict] = []
    maps: dict[str, tuple] = {}
    # The project's cells (the "+" variants, the policy alone) of every configuration first, then the paper's:
    # an interrupted protocol has the newest results first.
    jobs = [(spec, cell) for spec in cfg.map_sets() for cell in cells_of(cfg, spec)]
    jobs.sort(key=lambda job: job[1][1].split("-")[0] not in EXTENDED + (POLICY,))
    for spec, (planner, variant) in jobs:
        cfgname = spec.name
        if cfgname not in maps:
            insts, paths = maps_for(cfg, out, spec)
            if procs > 1:  # several hosts: this process plans every P-th map of each cell
                mine = distributed.host_slice(len(insts))
                insts, paths = [insts[i] for i in mine], [paths[i] for i in mine]
            maps[cfgname] = (insts, paths)
        insts, paths = maps[cfgname]
        label = variant if planner != "ompl" else variant.upper()
        path = cell_path(out, planner, cfgname, label)
        if procs > 1:
            path = path[:-4] + f".{me}of{procs}.csv"
        if not os.path.exists(path) and procs == 1:
            merged = merged_parts(path)
            if merged is not None:
                write_results(path, merged)
                log(f"[merge] {planner} {cfgname} {label}: joined the parts of a multi-host run")
        if os.path.exists(path):
            log(f"[skip] {planner} {cfgname} {label}: done ({path})")
            all_rows += read_results(path)
            continue
        t0 = time.perf_counter()
        if planner == "ompl":
            rows = run_baseline_cell(cfg, paths, variant, out, cfgname)
        elif planner == "expert":
            rows = run_expert_cell(insts, out, cfgname, progress)
        elif planner == "rollout":
            rows = run_policy_cell(cfg, insts, variant, out, cfgname, cache)
        else:
            rows = run_planner_cell(cfg, insts, planner, variant, out, cfgname, cache, progress,
                                    partial_path(path), spec.batch)
        write_results(path, rows)
        if os.path.exists(partial_path(path)):
            os.remove(partial_path(path))
        solved = sum(int(r["success"]) for r in rows)
        log(f"[done] {planner} {cfgname} {label}: {solved}/{len(rows)} solved in {time.perf_counter() - t0:.1f}s")
        all_rows += read_results(path)
        if procs == 1:  # the merged outputs after every cell: an interrupted run's tables are as far as it got
            write_outputs(folder_rows(out), out, budget_line(cfg))
    if procs > 1:
        log(f"process {me}/{procs}: cells written; rerun the same command as one process to merge them")
        return all_rows
    # The merged outputs cover every finished cell in the folder, also those of earlier calls
    # (e.g. a sequential run added to a joint one).
    all_rows = folder_rows(out)
    write_outputs(all_rows, out, budget_line(cfg))
    return all_rows


def budget_line(cfg: EvalConfig) -> str:
    """One sentence that states what budget every map had."""
    budget = [f"{cfg.time_limit:g} s of its own share of the machine"] if cfg.time_limit else []
    if cfg.max_iterations:
        budget.append(f"{cfg.max_iterations} expansions")
    own = sorted({f"{spec.maps} for {spec.name}" for spec in cfg.map_sets() if spec.maps not in (None, cfg.maps)})
    maps = f"{cfg.maps} maps per configuration" + (f" ({', '.join(own)})" if own else "")
    return (f"Budget per map: {' and '.join(budget) or 'none'} (seed {cfg.seed}, {maps}, "
            f"tree capacity {cfg.capacity}).")


def folder_rows(out: str) -> list[dict]:
    import re

    part = re.compile(r"\.\d+of\d+\.csv$")  # a multi-host part, merged into its cell file
    paths = [p for p in sorted(glob.glob(os.path.join(out, "cells", "*.csv")))
             if not part.search(p) and not p.endswith(".partial.csv")]  # unfinished cells wait for a rerun
    return [r for p in paths for r in read_results(p)]


def merged_parts(path: str) -> list[dict] | None:
    """The rows of a cell that P processes planned in parts (``X.<p>ofP.csv``), once all exist."""

    parts = glob.glob(glob.escape(path[:-4]) + ".*of*.csv")
    if not parts:
        return None
    total = int(parts[0].rsplit("of", 1)[1][:-4])
    if len(parts) != total:
        return None
    rows = [r for p in parts for r in read_results(p)]
    return sorted(rows, key=lambda r: r["map"])


# Settings that change what a finished cell holds: a rerun with other values must not reuse it.
CELL_SETTINGS = ("maps", "time_limit", "max_iterations", "seed", "capacity", "steer", "distance", "time_budget")
# What --time-limit meant when a folder's cells were made (folders from before per-map
# accounting have none, and are refused: their limit was one batch's wall clock).
TIME_BUDGET = "per-map share"


def check_settings(cfg: EvalConfig, out: str) -> None:
    """Record the cell-defining settings in OUT/settings.json; refuse a rerun that changes them."""
    guard_settings(out, {k: getattr(cfg, k, None) for k in CELL_SETTINGS} | {"time_budget": TIME_BUDGET}, "cells")
    # Each configuration's map count (some have their own): a rerun must keep it, or its cells would mix.
    path = os.path.join(out, "map_counts.json")
    counts = {}
    if os.path.exists(path):
        with open(path) as fh:
            counts = json.load(fh)
    for spec in cfg.map_sets():
        want = spec.maps or cfg.maps
        if counts.setdefault(spec.name, want) != want:
            raise InputError(path, spec.name, f"this folder holds {counts[spec.name]} maps of {spec.name}, not {want}; "
                                              "use another --out")
    atomic_write_text(path, json.dumps(counts, indent=1, sort_keys=True) + "\n")


def write_outputs(rows: list[dict], out: str, budget: str = "") -> None:
    write_results(os.path.join(out, "results.csv"), rows)
    from ldh_jax.core.fileio import atomic_write_text

    atomic_write_text(os.path.join(out, "summary.md"), (budget + "\n\n" if budget else "") + report.markdown_table(rows))
    report.bar_charts(rows, os.path.join(out, "fig3.png"), title=budget)


def parse_args(argv=None) -> tuple[EvalConfig, argparse.Namespace]:
    """The config of ``--protocol`` (default: EvalConfig's fields) with the flags given on top."""
    ap = argparse.ArgumentParser(prog="python -m experiments.evaluate", description=__doc__.split("\n")[0])
    ap.add_argument("--protocol", choices=sorted(PROTOCOLS), default=None,
                    help="preset: paper (6 configs, 100 maps, 600 s per map) or cpu (8 configs with 32 robots, 25 "
                         "maps, 8 s per map); flags given explicitly override it")
    ap.add_argument("--robots", type=int, nargs="+", help="robot counts")
    ap.add_argument("--density", type=float, nargs="+", dest="densities", help="obstacle densities")
    ap.add_argument("--placement", nargs="+", dest="placements", choices=PLACEMENTS,
                    help="starts and goals at free-cell centres (cells, the paper's) or anywhere in free space (free)")
    ap.add_argument("--maps", type=int, help="maps per config (paper: 100)")
    ap.add_argument("--variants", nargs="+",
                    help="NONE STEER DISTANCE BOTH (the paper's), STEER+ BOTH+ (with policy extensions; -L<n> -G<n> "
                         "set their lengths), POLICY (the steer head alone in closed loop); modifiers: -analytic (PD "
                         "steer and metric distance as the heads, the control), -safe (H_s behind the safety layer), "
                         "-truncate (a rejected edge keeps its longest valid prefix)")
    ap.add_argument("--baselines", nargs="*", default=None,
                    help="ompl-rrt ompl-sst (needs pip install -e .[baselines]); default: the protocol's, else both "
                         "when the extra is installed and there is a --time-limit; give the flag with no names for none")
    ap.add_argument("--planner", choices=PLANNERS, help="joint (the batched RRT) or sequential (robot by robot)")
    ap.add_argument("--sequential", nargs="*", default=None,
                    help="sequential-planner variants run beside the joint ones (paper/cpu: NONE BOTH)")
    ap.add_argument("--side-robots", type=int, nargs="+",
                    help="robot counts of the sequential and OMPL cells (paper/cpu: 4; default: all)")
    ap.add_argument("--time-limit", type=float,
                    help="seconds of its own share of the machine per map (map_seconds; paper: 600); "
                         "machine-dependent, unlike --max-iterations")
    ap.add_argument("--max-iterations", type=int,
                    help="expansions per map (results identical for a seed on any batch or device count)")
    ap.add_argument("--seed", type=int, help=f"maps and planner RNG (default {EVAL_SEED}, held out from training)")
    ap.add_argument("--batch", type=int, help="maps per batched call (does not change a map's budget)")
    ap.add_argument("--capacity", type=int, help="tree nodes per map")
    ap.add_argument("--steer", default=None, help="steer checkpoint (default: the shipped head)")
    ap.add_argument("--distance", default=None, help="distance checkpoint (default: the shipped head)")
    ap.add_argument("--workers", type=int, help="OMPL worker processes (default: one per core)")
    ap.add_argument("--devices", type=int, default=None, help="local devices to shard maps over (default: all)")
    ap.add_argument("--nn", default=None, choices=NN_SEARCHES,
                    help="nearest-node search (same plans; default: per backend)")
    ap.add_argument("--only", nargs="+", metavar="CONFIG",
                    help="run only these configurations of the protocol (names as in results.csv, e.g. n64_d10)")
    ap.add_argument("--out", metavar="DIR", default="runs/eval", help="output folder (resumable)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    ap.add_argument("--report-only", action="store_true",
                    help="plan nothing: rebuild results.csv, summary.md and fig3.png from the finished cells in --out")
    compile_cache.add_argument(ap)
    a = ap.parse_args(argv)
    fields = {f.name for f in dataclasses.fields(EvalConfig)}
    given = {k: tuple(v) if isinstance(v, list) else v for k, v in vars(a).items() if k in fields and v is not None}
    preset = PROTOCOLS.get(a.protocol, {})
    if "baselines" not in given and "baselines" not in preset:
        # OMPL has no iteration budget: under --time-limit 0 the default is no peers.
        timed = given.get("time_limit", preset.get("time_limit", EvalConfig.time_limit))
        given["baselines"] = tuple(BASELINES) if timed and ompl_installed() else ()
    if {"robots", "densities", "placements"} & given.keys():
        given.setdefault("extra", ())  # a grid given by hand replaces the protocol's, its extra configurations too
    cfg = EvalConfig(**{**preset, **given})
    if a.only:
        sets = {spec.name: spec for spec in cfg.map_sets()}
        unknown = [c for c in a.only if c not in sets]
        if unknown:
            raise InputError(None, "--only", f"unknown configuration {unknown[0]!r} (known: {', '.join(sets)})")
        keep = [sets[c] for c in a.only]
        cfg = dataclasses.replace(cfg, robots=(), extra=tuple(keep))
    return cfg, a


@cli_main(ImportError)
def main(argv=None) -> int:
    cfg, a = parse_args(argv)
    from ldh_jax.core import distributed

    compile_cache.configure(a.compile_cache)
    from ldh_jax.plan import check_devices

    distributed.initialize()  # several processes (Slurm, mpirun, JAX_* variables): before any backend

    check_devices(cfg.devices)
    rows = evaluate(cfg, a.out, progress=not a.no_progress, report_only=a.report_only)
    import jax

    if jax.process_count() == 1:
        print(report.markdown_table(rows))
        print(f"wrote {os.path.join(a.out, 'results.csv')}, summary.md and fig3.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
