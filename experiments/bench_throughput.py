"""Throughput of the batched planner kernel: plain RRT, and all four variants at real tree sizes.

``python -m experiments.bench_throughput [--quick] [--out runs/bench_throughput.json]``

Prints and writes:

* expansions/s and valid nodes/s for B maps x N robots (paper maps, density 0.1), with
  trees of fewer than 1k nodes (prefix tier 1024), compile time excluded;
* step time at ~1k live nodes for tree capacity 4k vs 64k (the cost must follow the live
  nodes, not the capacity);
* step time against the prefix tier at fixed capacity (what a growing tree pays);
* peak memory (process RSS; device peak where the backend reports it), after allocating
  the issue's target batch B=100 x N=16 x C=50k (full run only) next to its estimate;
* guided expansions (``--sections guided``): NONE, STEER, DISTANCE and BOTH with the shipped
  heads, N = 4, 8, 16, live trees of 1k, 10k and 30k nodes, at B = 1 and at the best B of
  the plain table (at most ``--max-batch``). With ``--trees grown`` (the default) the trees
  are real RRT trees, grown by the planner (NONE, to the node count) and kept in
  ``--tree-cache``; the nearest-node index depends on how a tree's nodes spread, so it must
  be measured on real trees. ``--trees synthetic`` uses uniform valid joint states instead
  (clear of boxes, walls and each other, speeds within bounds; :func:`synthetic_states`),
  for robot counts where growing 30k nodes would take hours (16 robots: almost every edge
  is rejected).
  Each row gives iterations/s (of the median call; the mean over all calls is in the JSON,
  with each call's time) and valid nodes/s (all calls) of the full step, the time of its parts
  measured as separate kernels (nearest search, heads, edge check with ApproxSteer,
  insertion; per map and step), and the memory-bandwidth bound of the full prefix scan
  (bandwidth / bytes the scan reads per step). Paths, in the same run, on the same trees,
  their calls alternating, and the tree sizes of one (variant, N, B) likewise (every
  (size, path) in turn: the 1k/30k ratios are timed side by side too): ``old`` runs the heads on full observations
  (``EngineConfig(node_cache=False)``) with the brute-force nearest scan (the code before
  issue #13), ``new`` from the per-node encoding caches, ``ahead`` as ``new`` searching a
  call's steps ahead in one pass (``run_chunk(..., ahead=steps)``, :func:`ldh_jax.planner.rrt.look_ahead`),
  ``index`` from the caches with the
  exact nearest-node index (:mod:`ldh_jax.planner.nn_index`), rebuilt inside the timed calls
  whenever its tail would overflow, as the engine does. The ratios use the mean over all
  calls, so the index's rebuilds are paid for. The guided problems have no goal set: a
  solved tree would stop iterating, and the shipped heads solve some of these maps within
  the timed calls.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import platform
import resource
import time

import jax
import jax.numpy as jnp
import numpy as np

from ldh_jax.distributed import shard_batch
from ldh_jax.fileio import atomic_write_json
from ldh_jax.generate import generate_maps
from ldh_jax.planner import PlannerConfig, bind_variant, init_tree, map_key, plan_instances, planning_problem, run_chunk
from ldh_jax.dynamics import edge_check
from ldh_jax.planner import VARIANTS
from experiments.bench_report import guided_ratios
from ldh_jax.planner import nn_index
from ldh_jax.planner.engine import _build_indexes, attach_caches, estimate_memory, padded_obstacles
from ldh_jax.planner.config import EngineConfig
from ldh_jax.planner.rrt import (
    approx_steer, distance_pick, encode_node, insert, learned_steer, look_ahead, node_encodings, node_fields,
    sample_target, scan_nearest,
)
from ldh_jax.planner.tree import node_table, prefix_for, tree_nbytes
from ldh_jax.problem import stack_problems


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


def _chunk(state, config, calls, prefix, mesh=None):
    """``calls`` x STEPS expansions, dispatched back to back, one sync; returns seconds."""
    trees, problems, keys, budgets = state
    t0 = time.perf_counter()
    for _ in range(calls):
        trees = run_chunk(trees, problems, keys, budgets, config, prefix=prefix, num_steps=steps_per_call(),
                          mesh=mesh)
    trees.count.block_until_ready()
    return (trees, problems, keys, budgets), time.perf_counter() - t0


def throughput(maps, config, prefix=1024, target_s=1.5, mesh=None):
    """Expansions/s and valid nodes/s with trees below ``prefix`` nodes (``mesh``: sharded maps)."""
    state = _setup(maps, config, mesh)
    run = lambda st, calls: _chunk(st, config, calls, prefix, mesh)
    state, compile_s = run(state, 1)  # compiles
    state, probe = run(state, 1)
    per_call = steps_per_call()
    calls = int(max(1, min((prefix - 3 * per_call) // per_call, target_s / max(probe, 1e-9))))
    it0, n0 = int(state[0].iterations.sum()), int(state[0].count.sum())
    state, dt = run(state, calls)
    it1, n1 = int(state[0].iterations.sum()), int(state[0].count.sum())
    steps = calls * steps_per_call()
    return {"steps": steps, "seconds": dt, "step_ms": 1e3 * dt / steps, "expansions_per_s": (it1 - it0) / dt,
            "nodes_per_s": (n1 - n0) / dt, "mean_nodes": n1 / len(maps), "compile_s": compile_s}


def step_time_at(maps, config, live=1000, prefix=2048, steps=192):
    """Step time (ms) once the trees hold about ``live`` nodes, scanning ``prefix`` slots.

    Grows and measures in whole calls of STEPS (the backend's), staying below ``prefix``.
    """
    state = _setup(maps, config)
    calls = max(2, steps // steps_per_call())
    while int(state[0].count.max()) < live:
        state, _ = _chunk(state, config, max(1, 128 // steps_per_call()), prefix)
    state, dt = _chunk(state, config, calls, prefix)
    return {"live_nodes": int(state[0].count.mean()), "prefix": prefix, "step_ms": 1e3 * dt / (calls * steps_per_call())}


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
        capacity[c] = step_time_at(maps, config.replace(capacity=c))
    ratio = capacity[65536]["step_ms"] / capacity[4096]["step_ms"]
    print(f"\nstep time at ~1k live nodes (B={cap_b}, N=4, prefix 2048): capacity 4k {capacity[4096]['step_ms']:.3f} ms,"
          f" 64k {capacity[65536]['step_ms']:.3f} ms (ratio {ratio:.2f}, target <= 1.5)")
    tiers = []
    big = config.replace(capacity=65536)
    state = _setup(maps, big)
    for p in ((1024, 4096) if args.quick else (1024, 4096, 16384, 65536)):
        state, _ = _chunk(state, big, 1, p)
        state, dt = _chunk(state, big, 2, p)
        tiers.append({"prefix": p, "step_ms": 1e3 * dt / (2 * steps_per_call())})
    print("step time vs prefix tier (capacity 64k): " + ", ".join(f"{t['prefix']}: {t['step_ms']:.3f} ms" for t in tiers))
    paper = estimate_memory(100, 16, 16, PlannerConfig(capacity=50_000))
    if not args.quick:  # allocate the memory target for real: B=100 x N=16 x C=50k
        plan_instances(generate_maps(16, 0.1, 100, 0), config.replace(capacity=50_000), max_iterations=40,
                       progress=False, keep_trees=False)
    mem = peak_memory()
    print(f"peak memory: RSS {mem['rss_peak_mb']:.0f} MB" + (f", device {mem['device_peak_mb']:.0f} MB" if "device_peak_mb" in mem else "")
          + f"{' after B=100 x N=16 x C=50k' if not args.quick else ''}; estimate for B=100 x N=16 x C=50k: "
          f"{paper / 1e9:.2f} GB (limit 24 GB)")
    return rows, {"capacity": config.capacity, "throughput": rows, "capacity_step_ms": {str(k): v for k, v in capacity.items()},
                  "capacity_ratio": ratio, "prefix_tiers": tiers, "memory": mem, "paper_scale_estimate_bytes": paper}


# --- Guided expansions at live tree sizes (issue 13) ----------------------------------------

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


def _components(config, steer_fn, distance_fn, prefix, ahead: int = 0):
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
                               prefix=prefix, steps=ahead)
            near, cand = scan_nearest(tree, found.x_rand[0], found.t_rand[0], config.lambda_t, config, k,
                                      prefix=prefix, ahead=(found, 0))
            return near + jnp.sum(found.slots) + (0 if cand is None else jnp.sum(cand))
        near, cand = scan_nearest(tree, x_rand, t_rand, config.lambda_t, config, k, prefix=prefix)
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
                slot = tree.count + i % 8  # stays below the prefix: a real write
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


def _index_runner(run, config, prefix: int, steps: int):
    """``run`` with the engine's index upkeep: (re)build before a call whose steps could overflow the tail."""
    state = {"age": None}

    def call(trees):
        shape = nn_index.layout(trees.num_robots, prefix, steps)
        del shape["size"]
        if state["age"] is None or state["age"] + steps > shape["tail"]:
            trees = _build_indexes(trees, config.velocity_weight, config.lambda_t, prefix=prefix, **shape)
            state["age"] = 0
        state["age"] += steps
        return run(trees)

    return call


def _guided_run(variant: str, n: int, live: int, batch: int, path: str, steer, distance, grown: str | None) -> dict:
    """One path at one tree size, compiled and warmed up: its trees, its jitted call and what its rows need."""
    steps = steps_per_call()
    prefix = prefix_for(live + 16 * steps, 2**40, 1024)
    binding = bind_variant(variant, PlannerConfig(capacity=prefix, tier_base=1024), steer, distance)
    config, fns = binding.config, (binding.steer_fn, binding.distance_fn)
    maps = generate_maps(n, 0.1, batch, 0)
    cache = tuple(path != "old" and fn is not None for fn in fns)
    trees, problems, keys, budgets = synthetic_trees(maps, live, config, fns, cache, grown=grown)
    # No goal set: a solved tree stops iterating, and the learned heads solve some of
    # these maps within the timed calls (the goal check itself still runs every step).
    problems = problems.replace(goal_threshold=jnp.full_like(problems.goal_threshold, -1.0))
    if path == "old":  # the code path before this work: row-major scan, heads on full observations
        trees = trees.replace(table=None)
    run = functools.partial(run_chunk, problems=problems, keys=keys, budgets=budgets, config=config,
                            steer_fn=fns[0], distance_fn=fns[1], prefix=prefix, num_steps=steps)
    if path == "ahead":
        run = functools.partial(run, ahead=steps)
    if path == "index":
        run = _index_runner(run, config, prefix, steps)
    t0 = time.perf_counter()
    trees = run(trees)
    trees.count.block_until_ready()
    compile_s = time.perf_counter() - t0
    trees = run(trees)  # a second warm-up call: the first after compiling can be far slower
    trees.count.block_until_ready()
    return {"trees": trees, "run": run, "cache": cache, "compile_s": compile_s, "calls": [], "problems": problems,
            "keys": keys, "live": live, "path": path, "prefix": prefix, "config": config, "fns": fns}


def guided(variant: str, n: int, lives: list[int], batch: int, paths: list[str], steer, distance, bandwidth: float,
           grown: str | None = None) -> list[dict]:
    """One configuration, one row per tree size and path: full-step throughput and the time split of its parts.

    Every (tree size, path) is visited in turn (1k old, 1k new, ..., 30k old, 30k new, 1k
    old, ...), so a load that comes and goes on a shared machine weighs on all of them
    alike, and the ratios between paths and between tree sizes are measured side by side.
    A visit is one untimed call (the first call after another kernel is slower) and
    ``VISIT_CALLS`` timed ones; each call is synced and timed, and the median call gives
    iterations/s.
    """
    steps = steps_per_call()
    runs = [_guided_run(variant, n, live, batch, path, steer, distance, grown) for live in lives for path in paths]
    for _ in range(UNTIMED_ROUNDS):  # untimed rounds in turn: the first calls after the other kernels' warm-up are slower
        round_s = 0.0
        for r in runs:
            t0 = time.perf_counter()
            r["trees"] = r["run"](r["trees"])
            r["trees"].count.block_until_ready()
            round_s += time.perf_counter() - t0
            r["done"] = [0, 0]  # iterations and nodes of the timed calls
    room = min((r["prefix"] - int(r["trees"].count.max())) // steps - 1 for r in runs)  # calls within the prefixes
    # From the last round, not the warm-up calls: the index's second call compiles its first rebuild.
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
        trees, per_call, path, prefix, config, fns = r["trees"], r["calls"], r["path"], r["prefix"], r["config"], r["fns"]
        scan_bytes = prefix * (n * 4 + 1) * 4  # states and times of the prefix, per map and step
        its, nodes = r["done"]  # of the timed calls only (the untimed ones grow the trees too)
        dt, median = float(np.sum(per_call)), float(np.median(per_call))
        split = {}
        ahead = steps if path == "ahead" else 0
        for name, fn in _components(config, *fns, prefix, ahead).items():
            per = COMPONENT_REPS * (ahead if name == "nearest" and ahead else 1)
            split[name + "_ms"] = 1e3 * _time(fn, trees, r["problems"], r["keys"], repeats=3) / per
        if path == "index":  # the components above read the index as the calls left it
            shape = nn_index.layout(n, prefix, steps)
            del shape["size"]
            one = functools.partial(nn_index.build_index, prefix=prefix, velocity_weight=config.velocity_weight,
                                    lambda_t=config.lambda_t, **shape)
            build = jax.jit(lambda t: jax.vmap(one)(t.states, t.times, t.count))  # not donating: timed thrice
            split["index_build_ms"] = 1e3 * _time(build, trees, repeats=3)
        rows.append({"variant": variant, "N": n, "live": r["live"], "prefix": prefix, "B": batch, "path": path,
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


def guided_table(args, plain_rows) -> tuple[list[dict], dict]:
    from ldh_jax.heads import load_distance, load_steer

    steer, distance = load_steer(None), load_distance(None)
    bandwidth = memory_bandwidth()
    print(f"\n# guided expansions, shipped heads, {args.trees} trees; memory bandwidth {bandwidth / 1e9:.1f} GB/s"
          " (one jitted sum); old = heads on full observations and row-major brute-force scan, new = cached"
          " encodings and coordinate-major brute-force scan,"
          " index = cached encodings and the exact nearest-node index")
    print(f"{'variant':>8} {'N':>3} {'live':>6} {'B':>3} {'path':>4} {'it/s':>8} {'nodes/s':>8} {'step ms':>8} "
          f"{'near ms':>8} {'heads ms':>8} {'edge ms':>8} {'ins ms':>7} {'scan bound it/s':>15}")
    # Finished configurations are kept in OUT.partial.json as they end: a crashed or interrupted
    # run resumes there (the same settings only), and the final JSON replaces it at the end.
    partial = args.out + ".partial.json"
    settings = {"robots": args.robots, "live": args.live, "variants": args.variants, "paths": args.paths,
                "trees": args.trees, "grown_max_robots": args.grown_max_robots, "steps": steps_per_call()}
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
                paths = args.paths  # NONE too: its old path is the row-major scan without the node table
                grown = args.tree_cache if args.trees == "grown" and n <= args.grown_max_robots else None
                lives = [live for live in args.live if (variant, n, live, b) not in done]
                if not lives:
                    continue
                jax.clear_caches()  # every configuration compiles its own kernels: do not keep them all
                new_rows = guided(variant, n, lives, b, paths, steer, distance, bandwidth, grown)
                rows.extend(new_rows)
                atomic_write_json(partial, {"settings": settings, "rows": rows})
                for r in new_rows:
                    print(f"{variant:>8} {n:>3} {r['live']:>6} {b:>3} {r['path']:>4} {r['iterations_per_s']:>8.0f} "
                          f"{r['nodes_per_s']:>8.0f} {r['step_ms']:>8.3f} {r['nearest_ms']:>8.3f} "
                          f"{r['heads_ms']:>8.3f} {r['edge_ms']:>8.3f} {r['insert_ms']:>7.3f} "
                          f"{r['scan_bound_iterations_per_s']:>15.0f}", flush=True)
    return rows, {"memory_bandwidth_bytes_per_s": bandwidth}


def ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",")]


def main(argv=None) -> int:
    global STEPS
    ap = argparse.ArgumentParser(prog="python -m experiments.bench_throughput", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="plain: B in {1, 16}, N = 4; guided: N = 4, 8, 1k and 30k nodes, NONE and BOTH, B = 1")
    ap.add_argument("--out", default="runs/bench_throughput.json")
    ap.add_argument("--steps-per-call", type=int, default=None,
                    help=f"static steps per jitted call (default: the engine's for this backend, {steps_per_call()})")
    ap.add_argument("--sections", default="plain,guided", help="comma list of: plain (NONE, small trees), guided")
    ap.add_argument("--robots", type=ints, default=None, help="guided: robot counts (default 4,8,16; quick 4,8)")
    ap.add_argument("--live", type=ints, default=None, help="guided: live nodes (default 1000,10000,30000; quick 1000,30000)")
    ap.add_argument("--variants", default=None, help="guided: comma list (default all four; quick NONE,BOTH)")
    ap.add_argument("--batches", type=ints, default=None, help="guided: B values (default 1 and the plain table's best B)")
    ap.add_argument("--max-batch", type=int, default=16, help="guided: cap on the best B (memory)")
    ap.add_argument("--paths", default="old,new,ahead,index",
                    help="guided: comma list of old (no encoding cache, row-major brute-force scan), new (cache, "
                         "coordinate-major brute-force scan), ahead (new, searching a call's steps ahead in one "
                         "pass), index (cache + index)")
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
    sections = set(args.sections.split(","))
    args.robots = args.robots or ([4, 8] if args.quick else [4, 8, 16])
    args.live = args.live or ([1000, 30000] if args.quick else [1000, 10000, 30000])
    args.variants = args.variants.split(",") if args.variants else (["NONE", "BOTH"] if args.quick else list(VARIANTS))
    args.paths = args.paths.split(",")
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
        result["guided"], extra = guided_table(args, rows)
        result.update(extra)
        result["ompl"] = ompl_rates(args.robots, args.ompl_seconds) if args.ompl_seconds > 0 else []
        result["guided_ratios"] = guided_ratios(result["guided"])
        for k, v in result["guided_ratios"].items():
            print(f"{k}: {v:.2f}")
    write_json(args.out, result)
    if os.path.exists(args.out + ".partial.json"):
        os.remove(args.out + ".partial.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
