"""The cells of an evaluation: its settings, variant names, their planner bindings, and the runners of one cell.

A cell is one (planner, configuration, variant) of :mod:`experiments.evaluate`: the joint or
sequential planner on the configuration's maps under a variant's binding, the steer policy alone in
closed loop (``POLICY``), an OMPL peer, or the centralized expert. Each runner returns the cell's
rows (:mod:`ldh_jax.instances.results` columns), every solution validated before it is written.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import sys
import time
from typing import Callable

from ldh_jax.core import machine
from ldh_jax.core.errors import InputError
from ldh_jax.core.fileio import deferred_interrupt
from ldh_jax.generate import EVAL_SEED
from ldh_jax.instances.problem import Instance
from ldh_jax.instances.results import read_results, write_results

VARIANTS = ("NONE", "STEER", "DISTANCE", "BOTH")  # the paper's
EXTENDED = ("STEER+", "BOTH+")  # the project's: the same mixing with policy extensions (ldh_jax.planner.extend)
POLICY = "POLICY"  # the steer head alone in closed loop (ldh_jax.learned.policy) on the same maps: the control
# A variant may carry modifiers, "<VARIANT>-<modifier>[-<modifier>]": the same binding with other heads or steps.
MODIFIERS = {
    "analytic": "the analytic heads (PD steer, per-robot metric distance) instead of the learned ones",
    "safe": "H_s (learned, or PD with -analytic) behind the safety layer (ldh_jax.learned.safety); POLICY-safe: the "
            "policy behind it",
    "truncate": "a rejected edge keeps its longest valid prefix (PlannerConfig.truncate)",
    "guided": "STEER+/BOTH+: goal extensions, POLICY: the closed loop, toward waypoints on each robot's shortest path "
              "(ldh_jax.learned.guidance)",
    "perturb": "STEER+/BOTH+: a goal target at a node whose goal rollout the tree holds sends some robots near the "
               "stuck ones to random spots nearby (PlannerConfig.perturb)",
}
BASELINES = {"ompl-rrt": "rrt", "ompl-sst": "sst"}
PLANNERS = ("joint", "sequential")


# The defaults are the README's main job, a first run in minutes: the paper's headline pair (NONE, BOTH),
# the trivial control (BOTH-analytic), the project's BOTH+ as the command line binds it and the guided policy
# alone, each beside the PD controller in the same slot (-analytic); the paper's STEER and DISTANCE ablations
# are in both protocols.
MAIN_JOB_VARIANTS = ("NONE", "BOTH", "BOTH-analytic", "BOTH+-safe-guided-perturb", "BOTH+-analytic-safe-guided-perturb",
                     "POLICY-safe-guided", "POLICY-analytic-safe-guided")


@dataclasses.dataclass(frozen=True)
class MapSet:
    """One configuration's maps: what ``ldh_jax.generate`` draws, and how many."""

    robots: int
    density: float
    placement: str = "cells"
    obstacles: str = "cells"  # the paper's 1 m cells, or db-CBS-style random boxes
    size: float | None = None  # workspace side [m]; None: the generator's default for the obstacles
    maps: int | None = None  # None: EvalConfig.maps
    robot_type: str = "double_integrator"
    variants: tuple[str, ...] | None = None  # None: EvalConfig.variants
    # Maps per batched call (None: EvalConfig.batch). A map's budget is its own share either way, but maps in a
    # batch step in lock-step, each waiting for the longest extension of the step: with 64 robots or more one
    # map's robots fill the vector units alone.
    batch: int | None = None

    @property
    def name(self) -> str:
        return config_name(self.robots, self.density, self.placement, self.obstacles, self.size)


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    robots: tuple[int, ...] = (4, 8)
    densities: tuple[float, ...] = (0.1,)
    placements: tuple[str, ...] = ("cells",)  # of the starts and goals (ldh_jax.generate.PLACEMENTS)
    maps: int = 3  # per config
    variants: tuple[str, ...] = MAIN_JOB_VARIANTS  # variants of ``planner``
    baselines: tuple[str, ...] = ()  # OMPL peers, at the ``side_robots`` counts
    planner: str = "joint"
    sequential: tuple[str, ...] = ()  # sequential-planner variants run beside the joint ones, at ``side_robots``
    side_robots: tuple[int, ...] | None = None  # robot counts of the sequential and OMPL cells; None: all
    time_limit: float = 3.0  # seconds of its own share of the machine per map (map_seconds)
    max_iterations: int | None = None
    seed: int = EVAL_SEED  # of the maps and of the planner's RNG
    batch: int = 100
    capacity: int = 50_000
    steer: str | None = None  # checkpoint; None: the shipped head
    distance: str | None = None
    workers: int = os.cpu_count() or 1  # OMPL worker processes
    devices: int | None = None  # local devices the planner shards maps over; None: all
    nn: str | None = None  # nearest-node search, "brute" or "ahead" (same plans); None: per backend
    extra: tuple[MapSet, ...] = ()  # configurations beside robots x densities x placements (other sizes, boxes)

    def map_sets(self) -> list[MapSet]:
        """Every configuration, in run order: robots x densities x placements, then ``extra``."""
        grid = [MapSet(n, d, p) for n, d, p in itertools.product(self.robots, self.densities, self.placements)]
        return grid + list(self.extra)


def config_name(n: int, density: float, placement: str = "cells", obstacles: str = "cells",
                size: float | None = None) -> str:
    """``n4_d10`` (the paper's cell-centre maps), ``n4_d10_free`` (starts and goals anywhere in free space),
    ``n8_b10_free`` (db-CBS-style random boxes), ``n128_d10_w16`` (a 16 m workspace, not the default)."""
    from ldh_jax.generate import DEFAULT_SIZE

    width = "" if size is None or float(size) == float(DEFAULT_SIZE[obstacles]) else f"_w{size:g}"
    kind = "d" if obstacles == "cells" else "b"
    return f"n{n}_{kind}{int(round(density * 100)):02d}{width}" + ("" if placement == "cells" else f"_{placement}")


# The centralized expert (train.expert's, its own search limits, no per-map budget) on the same maps: the control
# effort the learned heads imitate.
EXPERT = "EXPERT"


def learned_heads(cfg: EvalConfig, cache: dict):
    """The checkpoints ``cfg`` names (the shipped heads by default), loaded once per ``cache``."""
    if "heads" not in cache:
        from ldh_jax.learned import checkpoints as heads

        cache["heads"] = (heads.load_steer(cfg.steer), heads.load_distance(cfg.distance))
    return cache["heads"]


def plan_options(cfg: EvalConfig, progress: bool, batch: int | None = None):
    """The planner options of every cell: the per-map budgets, seed, batch (``batch``: a configuration's own)
    and devices."""
    from ldh_jax.planner import EngineConfig, PlanOptions

    return PlanOptions(seed=cfg.seed, time_limit=cfg.time_limit or None, max_iterations=cfg.max_iterations,
                       batch=batch or cfg.batch, progress=progress, keep_trees=False,
                       engine=EngineConfig(devices=cfg.devices, nn=cfg.nn))


STEP_MODIFIERS = {"L": "extend_steps", "G": "extend_goal_steps"}  # "-L10", "-G300": extension lengths of a "+" variant


def parse_variant(variant: str) -> tuple[str, tuple[str, ...], dict]:
    """``"BOTH+-safe-L10"`` -> ("BOTH+", ("safe",), {"extend_steps": 10}); InputError on an unknown name."""
    base, *mods = variant.split("-")
    numeric = {m[0]: int(m[1:]) for m in mods if m[:1] in STEP_MODIFIERS and m[1:].isdigit()}
    mods = tuple(m for m in mods if not (m[:1] in STEP_MODIFIERS and m[1:].isdigit()))
    known = VARIANTS + EXTENDED + (POLICY,)
    if (base not in known or any(m not in MODIFIERS for m in mods) or (numeric and base not in EXTENDED)
            or (base == POLICY and set(mods) - {"safe", "guided", "analytic"})
            or ("guided" in mods and base not in EXTENDED + (POLICY,)) or ("perturb" in mods and base not in EXTENDED)):
        raise InputError(None, "--variants", f"unknown variant {variant!r} (known: {', '.join(known)}, each optionally"
                         f" with -{'/-'.join(MODIFIERS)}, and for {'/'.join(EXTENDED)} -L<steps> -G<goal steps>; "
                         "POLICY takes -safe, -guided and -analytic only; -guided goes with STEER+, BOTH+ and POLICY, -perturb with "
                         "STEER+ and BOTH+)")
    return base, mods, {STEP_MODIFIERS[k]: v for k, v in numeric.items()}


def run_policy_cell(cfg: EvalConfig, insts: list[Instance], variant: str, out: str, cfgname: str,
                    cache: dict) -> list[dict]:
    """The steer head alone in closed loop on the cell's maps; each rollout validated as a per-robot plan."""
    from ldh_jax.learned.guidance import GuidanceConfig
    from ldh_jax.learned.policy import REASONS, RolloutConfig
    from ldh_jax.learned.safety import SafetyConfig
    from ldh_jax.instances.solution import save_solution
    from ldh_jax.exact.validator import validate
    from ldh_jax.learned.policy import rollout_instances
    from ldh_jax.core.timing import compile_seconds
    from train.rollout import to_solution

    _, mods, _ = parse_variant(variant)
    if "analytic" in mods:
        from ldh_jax.planner import analytic_heuristics

        steer_fn, _ = analytic_heuristics()
    else:
        steer_fn, _ = learned_heads(cfg, cache)
    rcfg = RolloutConfig(safety=SafetyConfig() if "safe" in mods else None,
                         guidance=GuidanceConfig() if "guided" in mods else None)
    sol_dir = os.path.join(out, "solutions", "rollout", variant, cfgname)
    rows = []
    t0, w0 = time.perf_counter(), time.time()
    # A map's time is its own share, as the planner's cells count it: its guidance fields and its share
    # of the rollouts' run, compilation apart (compile_seconds, as in the planner's rows).
    results = rollout_instances(steer_fn, insts, rcfg, batch=len(insts))
    wall, compiled = time.perf_counter() - t0, compile_seconds(w0, time.time())
    for inst, (res, seconds) in zip(insts, results):
        reason = REASONS[int(res.reason)]
        sol = to_solution(res, rcfg, {"planner": "rollout", "variant": variant, "dt": rcfg.dt})
        row = dict(map=inst.name, n_robots=inst.num_robots, variant=variant, planner="rollout", seed=cfg.seed,
                   success=False, reason=reason, iterations=1, map_seconds=seconds, nodes=int(res.num_steps) + 1,
                   wall_time=wall, compile_seconds=compiled, cost="", makespan="", solution="",
                   solution_iteration="", first_rollout=reason or "solved", **cell_fields(cfgname))
        if bool(res.success):
            report = validate(inst, sol)
            if report.valid:
                path = os.path.join(sol_dir, f"{inst.name}.yaml")
                save_solution(sol, path)
                row.update(success=True, cost=sol.computed_cost, makespan=sol.makespan,
                           solution=os.path.relpath(path, out), solution_iteration=1)
            else:
                row.update(reason=f"invalid: {report.errors[0]}", first_rollout="invalid")
        rows.append(row)
    return rows


def variant_binding(variant: str, capacity: int, learned: Callable[[], tuple]):
    """The planner binding of a variant name (:func:`parse_variant`); ``learned()`` gives the learned heads."""
    from ldh_jax.planner import PlannerConfig, bind_variant

    base, mods, steps = parse_variant(variant)
    steer_fn = distance_fn = None
    if "analytic" in mods:
        from ldh_jax.planner import analytic_heuristics

        steer_fn, distance_fn = analytic_heuristics()
    elif base != "NONE":
        steer_fn, distance_fn = learned()
    # Every component a cell binds is in its name: -safe (also -analytic-safe: PD behind the same layer),
    # -guided, -perturb; a "+" variant without them binds none (bind_variant's keywords).
    config = PlannerConfig(capacity=capacity, truncate="truncate" in mods, **steps)
    return bind_variant(base, config, steer_fn, distance_fn, safety="safe" in mods, guidance="guided" in mods,
                        perturb="perturb" in mods)


def cell_fields(cfgname: str) -> dict:
    """The columns every cell's row carries beside the planner's: its configuration, and the machine that ran
    the map (a resumed cell's rows keep the machine each map ran on)."""
    return {"config": cfgname, "machine": machine.label()}


def run_planner_cell(cfg: EvalConfig, insts: list[Instance], planner: str, variant: str, out: str, cfgname: str,
                     cache: dict, progress: bool, partial: str, batch: int | None = None) -> list[dict]:
    """The cell's rows; ``partial`` holds the finished maps' rows while it runs (:func:`partial_path`)."""
    from ldh_jax.plan import result_rows

    binding = variant_binding(variant, cfg.capacity, lambda: learned_heads(cfg, cache))
    sol_dir = os.path.join(out, "solutions", planner, variant, cfgname)
    if planner == "sequential":
        from ldh_jax.planner.sequential import plan_sequential as plan
    else:
        from ldh_jax.planner import plan_instances as plan
    # Each finished map's row goes to the cell's partial file at once, so an interrupted cell
    # keeps its finished maps and a rerun plans only the others.
    rows = read_results(partial) if os.path.exists(partial) else []
    kept = {r["map"] for r in rows}
    todo = [inst for inst in insts if inst.name not in kept]
    if kept:
        print(f"[resume] {planner} {cfgname} {variant}: {len(kept)} of {len(insts)} maps kept from an earlier run",
              file=sys.stderr, flush=True)

    def finished(i: int, result) -> None:
        with deferred_interrupt():  # the solution and the row that names it, both or neither
            row, = result_rows([todo[i]], [result], sol_dir, out, variant=variant, seed=cfg.seed, planner=planner)
            rows.append({**row, **cell_fields(cfgname)})
            write_results(partial, rows)

    if todo:
        if planner == "sequential":  # it reports every map at the end of its call
            results = plan(todo, binding.config, plan_options(cfg, progress, batch), steer_fn=binding.steer_fn,
                           distance_fn=binding.distance_fn)
            for i, result in enumerate(results):
                finished(i, result)
        else:
            plan(todo, binding.config, plan_options(cfg, progress, batch), steer_fn=binding.steer_fn,
                 distance_fn=binding.distance_fn, on_result=finished)
    order = {inst.name: i for i, inst in enumerate(insts)}
    return sorted(rows, key=lambda r: order[r["map"]])


def partial_path(cell: str) -> str:
    """Where a planner cell keeps the rows of its finished maps until the cell is whole."""
    return cell[:-4] + ".partial.csv"


def run_baseline_cell(cfg: EvalConfig, paths: list[str], name: str, out: str, cfgname: str) -> list[dict]:
    from experiments.baselines import ompl

    directory = os.path.join(out, "baselines", name, cfgname)
    rows = ompl.run_baseline(paths, BASELINES[name], cfg.time_limit, directory, cfg.workers, cfg.seed)
    for r in rows:
        r.update(cell_fields(cfgname))
        r["map_seconds"] = r["wall_time"]  # one map alone in its worker process: its share is its clock
        if r.get("solution"):
            r["solution"] = os.path.relpath(os.path.join(directory, r["solution"]), out)
    return rows


def run_expert_cell(insts: list[Instance], out: str, cfgname: str, progress: bool) -> list[dict]:
    """The centralized expert on the cell's maps (``train.expert``: roadmap, CBS, QP refinement, validated),
    resumable map by map in ``OUT/expert/<config>/``; a map's time is its wall clock (one map at a time)."""
    from ldh_jax.expert import ExpertConfig
    from train.expert import run_expert

    directory = os.path.join(out, "expert", cfgname)
    os.makedirs(directory, exist_ok=True)
    rows = run_expert(insts, directory, ExpertConfig(), progress=progress)
    for r in rows:
        r.update(cell_fields(cfgname), map_seconds=r["wall_time"], first_rollout="", solution_iteration="")
        if r.get("solution"):
            r["solution"] = os.path.relpath(os.path.join(directory, r["solution"]), out)
    return rows
