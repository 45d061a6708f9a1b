"""Throughput of the batched planner kernel: plain RRT, and all four variants at real tree sizes.

``python -m experiments.bench.throughput [--quick] [--sections plain guided extend] [--out DIR] [--name NAME]``

Prints and writes:

* expansions/s and valid nodes/s for B maps x N robots (paper maps, density 0.1), with
  trees of fewer than 1k nodes, compile time excluded;
* step time at ~1k live nodes for tree capacity 4k vs 64k (the cost must follow the live
  nodes, not the capacity);
* step time against the live nodes at fixed capacity (what a growing tree pays);
* peak memory (process RSS; device peak where the backend reports it), after allocating
  the issue's target batch B=100 x N=16 x C=50k (full run only) next to its estimate;
* guided expansions (``--sections guided``): all four variants with the shipped heads at
  real tree sizes, :mod:`experiments.bench.guided`.
"""

from __future__ import annotations

import argparse
import sys
import os
import platform
import resource
import time

import jax
import jax.numpy as jnp

from ldh_jax.core.errors import cli_main
from ldh_jax.core.distributed import shard_batch
from ldh_jax.core.fileio import atomic_write_json
from ldh_jax.generate import generate_maps
from ldh_jax.planner import PlannerConfig, VARIANTS, bind_variant, init_tree, map_key, plan_instances, planning_problem, run_chunk
from experiments.bench.report import guided_ratios
from ldh_jax.planner.engine import estimate_memory, padded_obstacles
from ldh_jax.planner.config import EngineConfig
from ldh_jax.planner.tree import tree_nbytes
from ldh_jax.instances.problem import stack_problems

def _setup(maps, config, mesh=None):
    """Trees, problems, keys and budgets for ``maps``; laid out over ``mesh`` if given."""
    problems = planning_problem(stack_problems(maps, padded_obstacles(maps, EngineConfig())))
    keys = jnp.stack([map_key(0, m.name) for m in maps])
    trees = jax.vmap(init_tree, in_axes=(0, None))(problems.start, config.capacity)
    budgets = jnp.full((len(maps),), 2**31 - 1, jnp.int32)
    return shard_batch((trees, problems, keys, budgets), mesh)


# Static steps per jitted call: the engine's default for this backend, resolved on first
# use (importing this module starts no JAX backend); --steps-per-call overrides it.
STEPS = None


def steps_per_call() -> int:
    global STEPS
    if STEPS is None:
        STEPS = EngineConfig().resolved().steps_per_call
    return STEPS


def _chunk(state, config, calls, mesh=None):
    """``calls`` x STEPS expansions, dispatched back to back, one sync; returns seconds."""
    trees, problems, keys, budgets = state
    t0 = time.perf_counter()
    for _ in range(calls):
        trees = run_chunk(trees, problems, keys, budgets, config, num_steps=steps_per_call(), mesh=mesh)
    trees.count.block_until_ready()
    return (trees, problems, keys, budgets), time.perf_counter() - t0


def throughput(maps, config, limit=1024, target_s=1.5, mesh=None):
    """Expansions/s and valid nodes/s with trees below ``limit`` nodes (``mesh``: sharded maps)."""
    state = _setup(maps, config, mesh)
    run = lambda st, calls: _chunk(st, config, calls, mesh)
    state, compile_s = run(state, 1)  # compiles
    state, probe = run(state, 1)
    per_call = steps_per_call()
    calls = int(max(1, min((limit - 3 * per_call) // per_call, target_s / max(probe, 1e-9))))
    it0, n0 = int(state[0].iterations.sum()), int(state[0].count.sum())
    state, dt = run(state, calls)
    it1, n1 = int(state[0].iterations.sum()), int(state[0].count.sum())
    steps = calls * steps_per_call()
    return {"steps": steps, "seconds": dt, "step_ms": 1e3 * dt / steps, "expansions_per_s": (it1 - it0) / dt,
            "nodes_per_s": (n1 - n0) / dt, "mean_nodes": n1 / len(maps), "compile_s": compile_s}


def step_time_at(maps, config, live=1000, steps=192, state=None):
    """Step time (ms) once the trees hold about ``live`` nodes, and the grown state (to grow on from).

    Grows and measures in whole calls of STEPS (the backend's); ``state``: trees to grow on.
    """
    state = _setup(maps, config) if state is None else state
    calls = max(2, steps // steps_per_call())
    while int(state[0].count.max()) < live:
        state, _ = _chunk(state, config, max(1, 128 // steps_per_call()))
    state, dt = _chunk(state, config, calls)
    return {"live_nodes": int(state[0].count.mean()), "step_ms": 1e3 * dt / (calls * steps_per_call())}, state


GROWING_MAPS = 4  # maps whose trees the step time against the live nodes grows


def peak_memory():
    out = {"rss_peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    stats = jax.devices()[0].memory_stats() or {}
    if "peak_bytes_in_use" in stats:
        out["device_peak_mb"] = stats["peak_bytes_in_use"] / 2**20
    return out


def machine_description() -> str:
    """The device, CPU count and processor, as the benchmark JSONs record them."""
    dev = jax.devices()[0]
    return f"{dev.platform}:{dev.device_kind}, {os.cpu_count()} CPU cores, {platform.processor() or platform.machine()}"


def write_json(path: str, result: dict) -> None:
    atomic_write_json(path, result)
    print(f"wrote {path}")


def plain_table(args) -> tuple[list[dict], dict]:
    """The NONE variant on small trees: throughput by B and N, capacity and prefix costs, memory."""
    batches, robots = ((1, 16), (4,)) if args.quick else ((1, 16, 64, 256), (4, 8, 16))
    config = bind_variant("NONE", PlannerConfig(capacity=4096)).config
    rows = []
    print(f"{'B':>4} {'N':>3} {'step ms':>9} {'expansions/s':>13} {'nodes/s':>10} {'per-map ratio':>14} {'compile s':>9}")
    for n in robots:
        base = None
        maps_all = generate_maps(n, 0.1, max(batches), 0)
        for b in batches:
            r = throughput(maps_all[:b], config)
            base = base or r["expansions_per_s"]
            r.update(B=b, N=n, speedup_vs_B1=r["expansions_per_s"] / base,
                     tree_mb=b * tree_nbytes(n, config.capacity) / 2**20)
            rows.append(r)
            print(f"{b:>4} {n:>3} {r['step_ms']:>9.3f} {r['expansions_per_s']:>13.0f} {r['nodes_per_s']:>10.0f} "
                  f"{r['speedup_vs_B1']:>13.1f}x {r['compile_s']:>9.1f}", flush=True)

    cap_b = 16 if not args.quick else 4
    maps = generate_maps(4, 0.1, cap_b, 0)
    capacity = {}
    for c in (4096, 65536):
        capacity[c], _ = step_time_at(maps, config.replace(capacity=c))
    ratio = capacity[65536]["step_ms"] / capacity[4096]["step_ms"]
    print(f"\nstep time at ~1k live nodes (B={cap_b}, N=4): capacity 4k {capacity[4096]['step_ms']:.3f} ms,"
          f" 64k {capacity[65536]['step_ms']:.3f} ms (ratio {ratio:.2f}, target <= 1.5)")
    growing, state = [], None
    big = config.replace(capacity=65536)
    few = maps[:GROWING_MAPS]  # grown one step at a time: a few maps keep the run short
    for live in ((1000, 4000) if args.quick else (1000, 4000, 16000, 32000)):
        row, state = step_time_at(few, big, live, state=state)
        growing.append(dict(row, B=len(few)))
    print(f"step time vs live nodes (B={len(few)}, N=4, capacity 64k): "
          + ", ".join(f"{t['live_nodes']}: {t['step_ms']:.3f} ms" for t in growing))
    paper = estimate_memory(100, 16, 16, PlannerConfig(capacity=50_000))
    if not args.quick:  # allocate the memory target for real: B=100 x N=16 x C=50k
        plan_instances(generate_maps(16, 0.1, 100, 0), config.replace(capacity=50_000), max_iterations=40,
                       progress=False, keep_trees=False)
    mem = peak_memory()
    print(f"peak memory: RSS {mem['rss_peak_mb']:.0f} MB" + (f", device {mem['device_peak_mb']:.0f} MB" if "device_peak_mb" in mem else "")
          + f"{' after B=100 x N=16 x C=50k' if not args.quick else ''}; estimate for B=100 x N=16 x C=50k: "
          f"{paper / 1e9:.2f} GB (limit 24 GB)")
    return rows, {"capacity": config.capacity, "throughput": rows, "capacity_step_ms": {str(k): v for k, v in capacity.items()},
                  "capacity_ratio": ratio, "growing": growing, "memory": mem, "paper_scale_estimate_bytes": paper}


@cli_main()
def main(argv=None) -> int:
    global STEPS
    ap = argparse.ArgumentParser(prog="python -m experiments.bench.throughput", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="plain: B in {1, 16}, N = 4; guided: N = 4, 8, 1k and 30k nodes, NONE and BOTH, B = 1")
    ap.add_argument("--out", default="runs/bench", metavar="DIR", help="folder for NAME.json (a rerun of guided resumes)")
    ap.add_argument("--name", default=None,
                    help="file name without .json (default: the sections joined by _, e.g. plain_guided)")
    ap.add_argument("--steps-per-call", type=int, default=None,
                    help=f"static steps per jitted call (default: the engine's for this backend, {steps_per_call()})")
    ap.add_argument("--sections", nargs="+", default=["plain", "guided"], choices=("plain", "guided", "extend"),
                    help="any of: plain (NONE, small trees), guided, extend (policy extensions against the "
                         "one-edge step, experiments.bench.extend)")
    ap.add_argument("--extend-maps", type=int, default=4, help="extend: maps per robot count")
    ap.add_argument("--extend-seconds", type=float, default=4.0, help="extend: seconds of each map's own share")
    ap.add_argument("--robots", type=int, nargs="+", default=None, help="guided: robot counts (default 4 8 16; quick 4 8)")
    ap.add_argument("--live", type=int, nargs="+", default=None,
                    help="guided: live nodes (default 1000 10000 30000; quick 1000 30000)")
    ap.add_argument("--variants", nargs="+", default=None, choices=VARIANTS,
                    help="guided: variants (default all four; quick NONE BOTH)")
    ap.add_argument("--batches", type=int, nargs="+", default=None,
                    help="guided: B values (default 1 and the plain table's best B)")
    ap.add_argument("--max-batch", type=int, default=16, help="guided: cap on the best B (memory)")
    ap.add_argument("--paths", nargs="+", default=["scan", "ahead"], choices=("scan", "ahead"),
                    help="guided: nearest searches to time: scan (brute force) and ahead (a call's steps in one pass)")
    ap.add_argument("--trees", default="grown", choices=("grown", "synthetic"),
                    help="guided: real RRT trees grown by the planner (cached in --tree-cache), or uniform valid states")
    ap.add_argument("--ompl-seconds", type=float, default=10.0,
                    help="guided: run OMPL's control::RRT this long on each N's first map for its propagations/s (0: skip)")
    ap.add_argument("--tree-cache", default="runs/bench_trees", help="guided: folder of grown trees")
    ap.add_argument("--grown-max-robots", type=int, default=8,
                    help="guided: grown trees up to this N, uniform valid states above (growing 30k nodes of"
                         " plain RRT at 16 robots takes hours); each row records which it used")
    args = ap.parse_args(argv)
    STEPS = args.steps_per_call or steps_per_call()
    sections = set(args.sections)
    args.file = os.path.join(args.out, (args.name or "_".join(dict.fromkeys(args.sections))) + ".json")
    args.robots = args.robots or ([4, 8] if args.quick else [4, 8, 16])
    args.live = args.live or ([1000, 30000] if args.quick else [1000, 10000, 30000])
    args.variants = args.variants or (["NONE", "BOTH"] if args.quick else list(VARIANTS))
    if args.quick and args.batches is None:
        args.batches = [1]
    machine = machine_description()
    print(f"# bench_throughput on {machine}; jax {jax.__version__}; load average {os.getloadavg()[0]:.1f}; "
          f"{steps_per_call()} steps per call")
    result = {"machine": machine, "jax": jax.__version__, "load_average": os.getloadavg()[0], "quick": args.quick,
              "steps_per_call": steps_per_call()}
    rows = []
    if "plain" in sections:
        rows, plain = plain_table(args)
        result.update(plain)
    if "guided" in sections:
        from experiments.bench.guided import guided_table, ompl_rates

        result["guided"], extra = guided_table(args, rows, steps_per_call())  # passed: run as __main__, this module is not the one bench_guided could import
        result.update(extra)
        result["ompl"] = ompl_rates(args.robots, args.ompl_seconds) if args.ompl_seconds > 0 else []
        result["guided_ratios"] = guided_ratios(result["guided"])
        for k, v in result["guided_ratios"].items():
            print(f"{k}: {v:.2f}")
    if "extend" in sections:
        from experiments.bench.extend import extend_rows

        result["extend"] = extend_rows(args.robots, args.extend_maps, args.extend_seconds)
    write_json(args.file, result)
    if os.path.exists(args.file + ".partial.json"):
        os.remove(args.file + ".partial.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
