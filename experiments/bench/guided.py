"""Guided expansions at real tree sizes: ``python -m experiments.bench.throughput --sections guided``.

NONE, STEER, DISTANCE and BOTH with the shipped heads, N = 4, 8, 16, live trees of 1k, 10k
and 30k nodes, at B = 1 and at the best B of the plain table (at most ``--max-batch``). With
``--trees grown`` (the default) the trees are real RRT trees, grown by the planner (NONE, to
the node count) and kept in ``--tree-cache``; the nearest-node index depends on how a tree's
nodes spread, so it must be measured on real trees (the search ahead's bound depends on it). ``--trees synthetic`` uses uniform valid
joint states instead (clear of boxes, walls and each other, speeds within bounds;
:func:`synthetic_states`), for robot counts where growing 30k nodes would take hours (16
robots: almost every edge is rejected).

Each row gives iterations/s of the median timed call (the mean over all calls is in the JSON,
with each call's time) and valid nodes/s (all timed calls) of the full step, the time of its
parts measured as separate kernels (nearest search, heads, edge check with ApproxSteer,
insertion; per map and step), and the memory-bandwidth bound of the scan of the live tiles
(bandwidth / bytes the scan reads per step). Paths, in the same run, on the same trees, and
the tree sizes of one (variant, N, B) are visited in turn (:func:`guided`), so the paths'
ratios and the 1k/30k ratios are timed side by side: ``scan`` runs the heads from the per-node
encoding caches with the brute-force nearest scan (``EngineConfig(nn="brute")``), ``ahead`` the
same searching a call's steps ahead in one pass (``run_chunk(..., ahead=steps)``,
:func:`ldh_jax.planner.ahead.look_ahead`). Ratios use :func:`experiments.bench.report.rate`
(the median call). The guided problems have no goal
set: a solved tree would stop iterating, and the shipped heads solve some of these maps
within the timed calls.
"""

from __future__ import annotations

import functools
import json
import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from ldh_jax.exact.dynamics import edge_check
from ldh_jax.core.fileio import atomic_write_json
from ldh_jax.generate import generate_maps
from ldh_jax.planner import PlannerConfig, bind_variant, init_tree, map_key, plan_instances, planning_problem, run_chunk
from ldh_jax.planner.config import EngineConfig
from ldh_jax.planner.engine import attach_caches, padded_obstacles
from ldh_jax.planner.ahead import look_ahead, pass_rows
from ldh_jax.planner.search import Scan, SearchAhead
from ldh_jax.planner.rrt import (
    approx_steer, distance_pick, encode_node, insert, learned_steer, node_encodings, node_fields, scan_nearest,
)
from ldh_jax.planner.sampling import sample_target
from ldh_jax.planner.nearest import SCAN_TILE
from ldh_jax.planner.tree import node_table, prefix_for
from ldh_jax.instances.problem import stack_problems

GUIDED_SECONDS = 3.0  # timed wall time per tree size of a configuration, all paths (after two warm-up calls and a round), >= 3 calls
UNTIMED_ROUNDS = 2  # untimed calls of every (tree size, path) in turn, after the two warm-up calls of each
VISIT_CALLS = 2  # timed calls of one (tree size, path) in a row, after an untimed one
COMPONENT_REPS = 256  # repetitions of each component kernel in one timed call (best of 3 calls)


def synthetic_states(inst, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` valid joint states [count, N, 4] of ``inst``: node 0 is the start.

    Positions are uniform in the free workspace (clear of boxes, walls and other robots),
    velocities uniform in each robot's velocity disc. They stand in for a grown tree: the
    cost of a step does not depend on where the nodes are, and growing 30k valid nodes at
    16 robots (where most edges are rejected) would take hours.
    """
    n, r = inst.num_robots, float(np.max(inst.radius))
    lo, hi = np.asarray(inst.workspace_min) + r, np.asarray(inst.workspace_max) - r
    pos = np.zeros((count, n, 2))
    for i in range(n):
        todo = np.arange(count)
        while todo.size:
            p = rng.uniform(lo, hi, (todo.size, 2))
            closest = np.clip(p[:, None, :], inst.box_lo[None], inst.box_hi[None])
            ok = np.all(np.linalg.norm(p[:, None, :] - closest, axis=-1) > r + 0.01, axis=-1)
            if i:
                ok &= np.all(np.linalg.norm(p[:, None, :] - pos[todo, :i], axis=-1) > 2 * r + 0.01, axis=-1)
            pos[todo[ok], i] = p[ok]
            todo = todo[~ok]
    speed = np.asarray(inst.max_velocity) * 0.99 * np.sqrt(rng.random((count, n)))
    angle = 2 * np.pi * rng.random((count, n))
    vel = np.stack([speed * np.cos(angle), speed * np.sin(angle)], axis=-1)
    states = np.concatenate([pos, vel], axis=-1).astype(np.float32)
    states[0] = inst.starts
    return states


@functools.partial(jax.jit, static_argnames=("cache",))
def _fill_caches(trees, problems, config, fns, cache):
    """The encodings of every slot (lax.map over nodes): caches for the heads marked in ``cache``."""
    def one(tree, problem):
        out = {}
        for name, fn, on in zip(("steer_cache", "distance_cache"), fns, cache):
            if on:
                out[name] = jax.lax.map(lambda x: node_encodings(fn, x, problem, config), tree.states, batch_size=256)
        return tree.replace(**out)
    return jax.vmap(one)(trees, problems)


def grown_nodes(inst, live: int, cache_dir: str) -> dict:
    """A real RRT tree of ``live`` nodes on ``inst`` (NONE, seed 0, grown to capacity), cached as .npz."""
    path = os.path.join(cache_dir, f"{inst.name}_{live}.npz")
    # A tree grown to capacity C is the first C nodes of the same seed's larger tree (capacity
    # changes no result: tests/test_planner_rrt.py), so a larger cached tree serves too.
    sizes = sorted(int(f[len(inst.name) + 1:-4]) for f in (os.listdir(cache_dir) if os.path.isdir(cache_dir) else [])
                   if f.startswith(inst.name + "_") and f.endswith(".npz") and f[len(inst.name) + 1:-4].isdigit())
    larger = next((size for size in sizes if size >= live), None)
    if larger is not None:
        with np.load(os.path.join(cache_dir, f"{inst.name}_{larger}.npz")) as z:
            return {k: z[k][:live] for k in ("states", "times", "parents")}
    (res,) = plan_instances([inst], bind_variant("NONE", PlannerConfig(capacity=live)).config, seed=0,
                            max_iterations=200 * live, progress=False)
    if res.nodes < live:
        raise RuntimeError(f"{inst.name}: the tree stopped at {res.nodes} nodes ({res.reason or 'solved'})")
    nodes = {"states": res.tree.states, "times": res.tree.times, "parents": res.tree.parents}
    os.makedirs(cache_dir, exist_ok=True)
    tmp = path + ".tmp.npz"
    np.savez(tmp, **nodes)
    os.replace(tmp, path)
    return nodes


def synthetic_nodes(inst, live: int, rng) -> dict:
    parents = np.full(live, -1, np.int32)
    parents[1:] = (rng.random(live - 1) * np.arange(1, live)).astype(np.int32)
    times = np.zeros(live, np.float32)
    times[1:] = np.sort(rng.uniform(0, 30, live - 1))
    return {"states": synthetic_states(inst, live, rng), "times": times, "parents": parents}


def synthetic_trees(maps, live: int, config, fns, cache, seed=0, grown: str | None = None):
    """Trees [B, C, ...] of ``live`` valid nodes each, with encoding caches where ``cache`` says.

    ``grown``: a folder of grown trees (:func:`grown_nodes`); None: synthetic states.
    """
    rng = np.random.default_rng(seed)
    problems = planning_problem(stack_problems(maps, padded_obstacles(maps, EngineConfig())))
    trees = jax.vmap(init_tree, in_axes=(0, None))(problems.start, config.capacity)
    states = np.zeros(trees.states.shape, np.float32)
    times = np.zeros(trees.times.shape, np.float32)
    parents = np.full(trees.parents.shape, -1, np.int32)
    for b, inst in enumerate(maps):
        nodes = grown_nodes(inst, live, grown) if grown else synthetic_nodes(inst, live, rng)
        states[b, :live], times[b, :live], parents[b, :live] = nodes["states"], nodes["times"], nodes["parents"]
    trees = trees.replace(states=jnp.asarray(states), times=jnp.asarray(times), parents=jnp.asarray(parents),
                          table=node_table(jnp.asarray(states), jnp.asarray(times), trees.controls, trees.durations, trees.costs),
                          count=jnp.full((len(maps),), live, jnp.int32))
    if any(cache):
        trees = attach_caches(trees, problems, config, fns, cache)
        trees = _fill_caches(trees, problems, config, fns, cache)
    keys = jnp.stack([map_key(0, m.name) for m in maps])
    return trees, problems, keys, jnp.full((len(maps),), 2**31 - 1, jnp.int32)


def _components(config, steer_fn, distance_fn, ahead: int = 0):
    """Jitted kernels [B] of the step's parts, each repeated COMPONENT_REPS times: name -> fn.

    ``ahead`` > 1: the nearest part is one :func:`look_ahead` of that many steps per
    repetition plus one step's scan of the nodes added since, so dividing by COMPONENT_REPS
    gives ``ahead`` steps' search: :func:`guided` divides it by ``ahead`` as well.
    """
    def inputs(tree, problem, key, i):
        k_t, k_s = jax.random.split(jax.random.fold_in(key, i))
        x_rand, t_rand, _ = sample_target(k_t, problem, config)
        return x_rand, t_rand, k_s, (i * 7919) % tree.count

    def nearest(tree, problem, key, i):
        x_rand, t_rand, _, _ = inputs(tree, problem, key, i)
        k = None if distance_fn is None else config.k_nearest
        if ahead > 1:
            found = look_ahead(tree.replace(iterations=tree.iterations + i * ahead), problem, key, config, k,
                               steps=ahead, rows=pass_rows(ahead, config.goal_bias))
            near, cand = scan_nearest(tree, found.x_rand[0], found.t_rand[0], config.lambda_t, config, k,
                                      ahead=(found, 0))
            return near + jnp.sum(found.slots) + (0 if cand is None else jnp.sum(cand))
        near, cand = scan_nearest(tree, x_rand, t_rand, config.lambda_t, config, k)
        return near + (0 if cand is None else jnp.sum(cand))

    def heads(tree, problem, key, i):
        x_rand, t_rand, _, node = inputs(tree, problem, key, i)
        out = jnp.float32(0)
        if distance_fn is not None:
            cand = (node + jnp.arange(config.k_nearest)) % tree.count
            out += distance_pick(tree, problem, cand, x_rand, t_rand, config.lambda_t, config, distance_fn)
        if steer_fn is not None:
            out += jnp.sum(learned_steer(tree, problem, node, x_rand, config, steer_fn))
        rows = encode_node(tree, problem, tree.states[node], config, steer_fn, distance_fn)
        return out + sum(jnp.sum(r) for r in rows.values())

    def edge(tree, problem, key, i):
        x_rand, _, k_s, node = inputs(tree, problem, key, i)
        u = approx_steer(k_s, tree.states[node], x_rand, 0.4, problem, config)
        x1, ok = edge_check(tree.states[node], u, 0.4, problem, margin=config.edge_margin)
        return jnp.sum(x1) + ok

    def repeat(part):
        def run(trees, problems, keys):
            body = lambda i, acc: acc + jax.vmap(part, in_axes=(0, 0, 0, None))(trees, problems, keys, i)
            return jax.lax.fori_loop(0, COMPONENT_REPS, body, jnp.zeros(keys.shape, jnp.float32))
        return jax.jit(run)

    def inserts(trees, problems, keys):
        def body(i, t):
            def one(tree, problem):
                node = (i * 7919) % tree.count
                rows = {name: getattr(tree, name)[node] for name in ("steer_cache", "distance_cache")
                        if getattr(tree, name) is not None}
                slot = tree.count + i % 8  # stays below the capacity: a real write
                x, t, u, c = node_fields(tree, node, "states", "times", "controls", "costs")  # as the step reads
                return insert(tree, slot, x, t + 0.1, node, u, jnp.float32(0.1), c, lambda _: rows)[0]
            return jax.vmap(one)(t, problems)
        return jax.lax.fori_loop(0, COMPONENT_REPS, body, trees)  # all of it: the writes must not be dead code

    return {"nearest": repeat(nearest), "heads": repeat(heads), "edge": repeat(edge), "insert": jax.jit(inserts)}


def _time(fn, *args, repeats=2):
    """Seconds of one call, best of ``repeats`` after a compiling call."""
    jax.block_until_ready(fn(*args))
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def memory_bandwidth() -> float:
    """Bytes/s that one jitted sum streams from a 256 MB array (best of 3)."""
    a = jnp.ones((64 * 2**20,), jnp.float32)
    f = jax.jit(jnp.sum)
    return a.nbytes / _time(f, a, repeats=3)


def _guided_run(variant: str, n: int, live: int, batch: int, path: str, steer, distance, grown: str | None,
                steps: int) -> dict:
    """One path at one tree size, compiled and warmed up (calls of ``steps`` steps): its trees, its jitted call
    and what its rows need."""
    capacity = prefix_for(live + 16 * steps, 2**40, 1024)  # room for the timed calls
    binding = bind_variant(variant, PlannerConfig(capacity=capacity), steer, distance)
    config, fns = binding.config, (binding.steer_fn, binding.distance_fn)
    maps = generate_maps(n, 0.1, batch, 0)
    cache = tuple(fn is not None for fn in fns)
    trees, problems, keys, budgets = synthetic_trees(maps, live, config, fns, cache, grown=grown)
    # No goal set: a solved tree stops iterating, and the learned heads solve some of
    # these maps within the timed calls (the goal check itself still runs every step).
    problems = problems.replace(goal_threshold=jnp.full_like(problems.goal_threshold, -1.0))
    search = SearchAhead(steps, 0, None, config.goal_bias) if path == "ahead" else Scan()  # as the engine runs them
    trees = search.prepare(trees, problems, config, 1 if fns[1] is None else config.k_nearest)
    run = functools.partial(run_chunk, problems=problems, keys=keys, budgets=budgets, config=config,
                            steer_fn=fns[0], distance_fn=fns[1], num_steps=steps,
                            **search.chunk_args(capacity))
    t0 = time.perf_counter()
    trees = run(trees)
    trees.count.block_until_ready()
    compile_s = time.perf_counter() - t0
    trees = run(trees)  # a second warm-up call: the first after compiling can be far slower
    trees.count.block_until_ready()
    return {"trees": trees, "run": run, "cache": cache, "compile_s": compile_s, "calls": [], "problems": problems,
            "keys": keys, "live": live, "path": path, "capacity": capacity, "config": config, "fns": fns}


def guided(variant: str, n: int, lives: list[int], batch: int, paths: list[str], steer, distance, bandwidth: float,
           grown: str | None, steps: int) -> list[dict]:
    """One configuration, one row per tree size and path: full-step throughput and the time split of its parts.

    Every (tree size, path) is visited in turn (1k scan, 1k ahead, ..., 30k scan, 30k ahead, 1k
    scan, ...), so a load that comes and goes on a shared machine weighs on all of them
    alike, and the ratios between paths and between tree sizes are measured side by side.
    A visit is one untimed call (the first call after another kernel is slower) and
    ``VISIT_CALLS`` timed ones; each call is synced and timed, and the median call gives
    iterations/s.
    """
    runs = [_guided_run(variant, n, live, batch, path, steer, distance, grown, steps) for live in lives for path in paths]
    for _ in range(UNTIMED_ROUNDS):  # untimed rounds in turn: the first calls after the other kernels' warm-up are slower
        round_s = 0.0
        for r in runs:
            t0 = time.perf_counter()
            r["trees"] = r["run"](r["trees"])
            r["trees"].count.block_until_ready()
            round_s += time.perf_counter() - t0
            r["done"] = [0, 0]  # iterations and nodes of the timed calls
    room = min((r["capacity"] - int(r["trees"].count.max())) // steps - 1 for r in runs)  # calls within the capacities
    # From the last round, not the warm-up calls.
    calls = int(max(3, min(room, GUIDED_SECONDS * len(lives) / max(round_s, 1e-9))))
    # Visits in turn, each an untimed call (the first call after another kernel ran is
    # slower) and VISIT_CALLS timed ones.
    visits = max(2, min(room // (1 + VISIT_CALLS), -(-calls // VISIT_CALLS)))
    for _ in range(visits):
        for r in runs:
            r["trees"] = r["run"](r["trees"])
            r["trees"].count.block_until_ready()
            for _ in range(VISIT_CALLS):
                before = int(r["trees"].iterations.sum()), int(r["trees"].count.sum())
                t0 = time.perf_counter()
                r["trees"] = r["run"](r["trees"])
                r["trees"].count.block_until_ready()
                r["calls"].append(time.perf_counter() - t0)
                r["done"][0] += int(r["trees"].iterations.sum()) - before[0]
                r["done"][1] += int(r["trees"].count.sum()) - before[1]
    rows = []
    for r in runs:
        trees, per_call, path, config, fns = r["trees"], r["calls"], r["path"], r["config"], r["fns"]
        tiles = -(-int(trees.count.max()) // SCAN_TILE) * SCAN_TILE  # the scan reads its live tiles
        scan_bytes = tiles * (n * 4 + 1) * 4  # states and times of those slots, per map and step
        its, nodes = r["done"]  # of the timed calls only (the untimed ones grow the trees too)
        dt, median = float(np.sum(per_call)), float(np.median(per_call))
        split = {}
        ahead = steps if path == "ahead" else 0
        for name, fn in _components(config, *fns, ahead).items():
            per = COMPONENT_REPS * (ahead if name == "nearest" and ahead else 1)
            split[name + "_ms"] = 1e3 * _time(fn, trees, r["problems"], r["keys"], repeats=3) / per
        rows.append({"variant": variant, "N": n, "live": r["live"], "capacity": r["capacity"], "B": batch, "path": path,
                     "trees": "grown" if grown else "synthetic", "timed_with_live": list(lives),
                     "cached": list(r["cache"]), "iterations_per_s": its / len(per_call) / median,
                     "nodes_per_s": nodes / dt, "mean_iterations_per_s": its / dt,
                     "step_ms": 1e3 * median / steps, "call_ms": [1e3 * c for c in per_call],
                     "compile_s": r["compile_s"], **split, "scan_bound_iterations_per_s": bandwidth / scan_bytes})
    return rows


def ompl_rates(robots: list[int], seconds: float) -> list[dict]:
    """OMPL control::RRT's propagations/s on each N's first bench map (the existing peer), or [] without OMPL."""
    from experiments.baselines import ompl

    try:
        ompl.require_ompl()
    except ompl.MissingExtra:
        return []
    out = []
    for n in robots:
        inst = generate_maps(n, 0.1, 1, 0)[0]
        (_, row), = ompl.plan_many([inst], "rrt", seconds, 0, 1)
        out.append({"N": n, "planner": "OMPL-RRT", "map": inst.name, "seconds": seconds,
                    "propagations_per_s": float(row["propagations_per_s"] or 0.0)})
        print(f"OMPL-RRT N={n} {inst.name}: {out[-1]['propagations_per_s']:,.0f} propagations/s", flush=True)
    return out


def guided_table(args, plain_rows, steps: int) -> tuple[list[dict], dict]:
    from ldh_jax.learned.checkpoints import load_distance, load_steer

    steer, distance = load_steer(None), load_distance(None)
    bandwidth = memory_bandwidth()
    print(f"\n# guided expansions, shipped heads, {args.trees} trees; memory bandwidth {bandwidth / 1e9:.1f} GB/s"
          " (one jitted sum); scan = cached encodings and the brute-force scan, ahead = the same searching"
          " a call's steps ahead in one pass")
    print(f"{'variant':>8} {'N':>3} {'live':>6} {'B':>3} {'path':>4} {'it/s':>8} {'nodes/s':>8} {'step ms':>8} "
          f"{'near ms':>8} {'heads ms':>8} {'edge ms':>8} {'ins ms':>7} {'scan bound it/s':>15}")
    # Finished configurations are kept in OUT.partial.json as they end: a crashed or interrupted
    # run resumes there (the same settings only), and the final JSON replaces it at the end.
    partial = args.file + ".partial.json"
    settings = {"robots": args.robots, "live": args.live, "variants": args.variants, "paths": args.paths,
                "trees": args.trees, "grown_max_robots": args.grown_max_robots, "steps": steps}
    rows = []
    if os.path.exists(partial):
        with open(partial) as fh:
            saved = json.load(fh)
        if saved.get("settings") == settings:
            rows = saved["rows"]
            print(f"resuming: {len(rows)} rows from {partial}")
    done = {(r["variant"], r["N"], r["live"], r["B"]) for r in rows}
    for n in args.robots:
        best = max((r for r in plain_rows if r["N"] == n), key=lambda r: r["expansions_per_s"], default=None)
        batches = sorted({1, min(args.max_batch, best["B"] if best else 1)}) if args.batches is None else args.batches
        for b in batches:
            for variant in args.variants:
                paths = args.paths
                grown = args.tree_cache if args.trees == "grown" and n <= args.grown_max_robots else None
                lives = [live for live in args.live if (variant, n, live, b) not in done]
                if not lives:
                    continue
                jax.clear_caches()  # every configuration compiles its own kernels: do not keep them all
                new_rows = guided(variant, n, lives, b, paths, steer, distance, bandwidth, grown, steps)
                rows.extend(new_rows)
                atomic_write_json(partial, {"settings": settings, "rows": rows})
                for r in new_rows:
                    print(f"{variant:>8} {n:>3} {r['live']:>6} {b:>3} {r['path']:>4} {r['iterations_per_s']:>8.0f} "
                          f"{r['nodes_per_s']:>8.0f} {r['step_ms']:>8.3f} {r['nearest_ms']:>8.3f} "
                          f"{r['heads_ms']:>8.3f} {r['edge_ms']:>8.3f} {r['insert_ms']:>7.3f} "
                          f"{r['scan_bound_iterations_per_s']:>15.0f}", flush=True)
    return rows, {"memory_bandwidth_bytes_per_s": bandwidth}
