"""The batched driver: many maps per call, chunked jitted expansion, budgets, re-packing.

:func:`plan_instances` groups maps by robot count into batches of at most ``batch``
maps. Each batch grows its B trees in lock-step with :func:`ldh_jax.planner.rrt.run_chunk`;
between chunks a Python loop

* checks the batch's wall-clock limit (each batch gets ``time_limit`` seconds from its
  own start, compilation included) and the per-map iteration budgets,
* collects maps that finished (solved, budget or capacity spent) to the host, once,
* re-packs the unsolved maps into a smaller bucket (B, B/r, B/r^2, ..., 1) when enough
  have finished, so solved maps stop costing, with a bounded number of compiled shapes,
* picks the nearest-neighbour prefix tier and the chunk length (a number of calls of
  ``EngineConfig.steps_per_call`` static steps, aiming at ``chunk_seconds`` per chunk),
  and drives a tqdm bar. Calls within a chunk are dispatched without waiting, so the
  host syncs once per chunk, never per step.

Per-map results do not depend on the batch: every map has its own RNG stream derived
from ``(seed, map name)``, and a map's expansions depend only on that stream.

Devices: with ``EngineConfig.devices`` > 1 local devices (default: all), the map axis of
trees, problems, keys, budgets and moving obstacles is laid out over a 1-D mesh
(:mod:`ldh_jax.distributed`) and each device steps its own block of maps under
``shard_map``. The batch is padded to a multiple of the device count with budget-0 slots
(marked not live; they never write or report), buckets stay multiples of it, finished
maps are read from their own device's block, and only re-packs move trees between
devices. Per-map results are the same on any device count. With one device none of this
runs: the single-device path is the unsharded code.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
import time
import zlib
from typing import Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from ldh_jax.distributed import (
    batch_sharding, gather_batch, local_mesh, num_shards, pad_batch, padded_size, replicate, shard_batch, slot_block,
)
from ldh_jax.errors import InputError
from ldh_jax.planner.config import EngineConfig, PlannerConfig
from ldh_jax.planner.heuristics import DistanceFn, SteerFn
from ldh_jax.moving import MovingObstacles
from ldh_jax.planner.rrt import planning_problem, run_chunk
from ldh_jax.planner.tree import Tree, init_tree, path_to, prefix_for, tree_nbytes
from ldh_jax.problem import Instance, stack_problems
from ldh_jax.solution import Solution

INT32_MAX = 2**31 - 1


class PlannerMemoryError(InputError):
    """The batch would not fit the memory limit; raised before anything is allocated."""


@dataclasses.dataclass(frozen=True)
class MapResult:
    """The outcome for one map. ``tree`` is a host :class:`Tree` cut to ``nodes`` slots."""

    name: str
    n_robots: int
    success: bool
    reason: str  # "" when solved, else "timeout", "max_iterations" or "capacity"
    iterations: int  # expansions attempted
    nodes: int  # nodes in the tree, root included
    wall_time: float  # seconds from the batch start to the end of the chunk where it finished
    cost: float  # sum_i sum_k ||u_k^i||^2 dt_k (nan when unsolved)
    makespan: float  # seconds (nan when unsolved)
    solution: Optional[Solution]
    tree: Optional[Tree]
    partial: Optional[Solution] = None  # what an unsolved run did plan (success: false), if any


def map_key(seed: int, name: str) -> jax.Array:
    """The RNG stream of one map: fold_in(key(seed), crc32(name))."""
    return jax.random.fold_in(jax.random.key(seed), np.uint32(zlib.crc32(name.encode())))


def bucket_sizes(batch: int, ratio: int, multiple: int = 1) -> list[int]:
    """Batch sizes used for re-packing, largest first: B, ceil(B/r), ..., 1.

    With ``multiple`` > 1 (the device count) every size is rounded up to a multiple of
    it, ending at ``multiple``: each device keeps an equal block of maps.
    """
    def up(n: int) -> int:
        return -(-n // multiple) * multiple

    sizes = [up(batch)]
    while sizes[-1] > multiple and ratio > 1:
        nxt = up(max(1, math.ceil(sizes[-1] / ratio)))
        sizes.append(nxt if nxt < sizes[-1] else sizes[-1] - multiple)
    return sizes


def estimate_memory(batch: int, num_robots: int, num_obstacles: int, config: PlannerConfig,
                    engine: EngineConfig = EngineConfig()) -> int:
    """Bytes a batch may need at its peak.

    The trees are updated in place (donated), but a re-pack holds the old batch and the
    next bucket at once; the nearest search may materialize its prefix (at most the full
    capacity) per map; the problems are small.
    """
    trees = batch * tree_nbytes(num_robots, config.capacity)
    repack = trees / max(engine.bucket_ratio, 1)
    prefix = batch * config.capacity * (num_robots * 4 + 2) * 4
    problems = batch * (num_obstacles * 5 + num_robots * 12 + 8) * 4
    return int(trees + repack + prefix + problems)


def padded_obstacles(instances: Sequence[Instance], engine: EngineConfig) -> int:
    """Obstacle slots of a batch: the most boxes, rounded up to ``engine.obstacle_bucket``.

    Padded boxes are masked, so results do not change; rounding keeps batches with
    slightly different box counts on one compiled shape.
    """
    most = max(1, max(inst.num_obstacles for inst in instances))
    return -(-most // engine.obstacle_bucket) * engine.obstacle_bucket


def check_memory(batch, num_robots, num_obstacles, config, engine, log: Optional[Callable[[str], None]]) -> int:
    need = estimate_memory(batch, num_robots, num_obstacles, config, engine)
    gb = need / 1e9
    if log:
        log(f"planner: memory estimate {gb:.3g} GB for B={batch} maps x N={num_robots} robots x "
            f"C={config.capacity} nodes (limit {engine.memory_limit_gb:g} GB)")
    if gb > engine.memory_limit_gb:
        raise PlannerMemoryError(
            None, "batch",
            f"estimated planner memory {gb:.2f} GB for B={batch}, N={num_robots}, C={config.capacity} exceeds "
            f"the {engine.memory_limit_gb:g} GB limit; lower --batch or --capacity",
        )
    return need


@functools.partial(jax.jit, static_argnames=("prefix",))
def _take_slot(trees: Tree, slot: jax.Array, prefix: int) -> Tree:
    """One map's tree, cut to ``prefix`` slots (one compile per shape, not per slot)."""
    return jax.tree.map(lambda a: a[slot, :prefix] if a.ndim > 1 else a[slot], trees)


def _gather(tree, index: jax.Array):
    return jax.tree.map(lambda a: a[index], tree)


@functools.partial(jax.jit, static_argnames=("capacity", "sharding"))
def _init_trees(starts: jax.Array, capacity: int, sharding) -> Tree:
    """Empty trees [B, C, ...] created in place on the devices of ``sharding``."""
    return jax.lax.with_sharding_constraint(jax.vmap(init_tree, in_axes=(0, None))(starts, capacity), sharding)


def solution_of(tree: Tree, meta: Optional[dict] = None) -> Optional[Solution]:
    """The root-to-goal plan of a solved host tree, or None."""
    if not bool(tree.solved):
        return None
    path = path_to(tree, int(tree.goal_node))
    states = np.asarray(tree.states)[path]
    return Solution.from_joint(states, np.asarray(tree.controls)[path[1:]], np.asarray(tree.durations)[path[1:]],
                               success=True, meta=meta)


def _finish(inst: Instance, host: Tree, wall: float, budget: int, capacity: int, seed: int, keep_tree: bool) -> MapResult:
    nodes, iters = int(host.count), int(host.iterations)
    host = jax.tree.map(lambda a: np.asarray(a)[:nodes] if np.ndim(a) else np.asarray(a), host)
    sol = solution_of(host, meta={"planner": "ldh_jax.planner", "seed": seed, "iterations": iters, "nodes": nodes})
    if sol is not None:
        reason = ""
    elif iters >= budget:
        reason = "max_iterations"
    elif nodes >= capacity:
        reason = "capacity"
    else:
        reason = "timeout"
    return MapResult(
        name=inst.name, n_robots=inst.num_robots, success=sol is not None, reason=reason, iterations=iters,
        nodes=nodes, wall_time=wall, cost=sol.computed_cost if sol else math.nan,
        makespan=sol.makespan if sol else math.nan, solution=sol, tree=host if keep_tree else None,
    )


def plan_batch(
    instances: Sequence[Instance],
    config: PlannerConfig,
    *,
    steer_fn: Optional[SteerFn] = None,
    distance_fn: Optional[DistanceFn] = None,
    seed: int = 0,
    time_limit: Optional[float] = None,
    max_iterations: Optional[int] = None,
    engine: EngineConfig = EngineConfig(),
    progress: bool = True,
    keep_trees: bool = True,
    log: Optional[Callable[[str], None]] = None,
    budgets: Optional[Sequence[int]] = None,
    moving: Optional[MovingObstacles] = None,
) -> list[MapResult]:
    """Plan one batch of maps with the same robot count, all in lock-step.

    ``budgets`` gives each map its own iteration limit (default: ``max_iterations``).
    ``moving`` holds batched moving obstacles ``[B, ...]`` (the sequential planner).
    ``engine.devices`` local devices share the map axis (default: all); the batch is
    padded to a multiple of their count with budget-0 slots, which never produce results.
    """
    config.check()
    engine = engine.resolved()
    mesh = local_mesh(engine.devices)
    shards = num_shards(mesh)
    if config.beta_s > 0 and steer_fn is None:
        raise ValueError("beta_s > 0 needs a steer_fn (see ldh_jax.planner.bind_variant)")
    if config.beta_d > 0 and distance_fn is None:
        raise ValueError("beta_d > 0 needs a distance_fn (see ldh_jax.planner.bind_variant)")
    if steer_fn is not None and not isinstance(steer_fn, jax.tree_util.Partial):
        steer_fn = jax.tree_util.Partial(steer_fn)
    if distance_fn is not None and not isinstance(distance_fn, jax.tree_util.Partial):
        distance_fn = jax.tree_util.Partial(distance_fn)
    n_maps = len(instances)
    n_robots = instances[0].num_robots
    n_obs = padded_obstacles(instances, engine)
    capacity = config.capacity
    check_memory(n_maps, n_robots, n_obs, config, engine, log)
    default = INT32_MAX if max_iterations is None else int(max_iterations)
    budget_of = [default] * n_maps if budgets is None else [min(default, int(b)) for b in budgets]
    if len(budget_of) != n_maps:
        raise ValueError(f"budgets has {len(budget_of)} entries for {n_maps} maps")

    t_start = time.perf_counter()
    slots = list(range(n_maps)) + [0] * (padded_size(n_maps, mesh) - n_maps)  # slot -> map; pads repeat map 0
    live = [s < n_maps for s in range(len(slots))]  # per slot: a real, unfinished map (pads: False)
    problems = planning_problem(stack_problems([instances[m] for m in slots], n_obs))
    keys = jnp.stack([map_key(seed, instances[m].name) for m in slots])
    budgets = jnp.asarray([budget_of[m] if real else 0 for m, real in zip(slots, live)], jnp.int32)
    if mesh is None:
        trees = jax.vmap(init_tree, in_axes=(0, None))(problems.start, capacity)
    else:
        problems, keys, budgets = shard_batch((problems, keys, budgets), mesh)
        moving = None if moving is None else shard_batch(pad_batch(moving, len(slots)), mesh)
        steer_fn, distance_fn = replicate((steer_fn, distance_fn), mesh)  # e.g. heads restored onto device 0
        trees = _init_trees(problems.start, capacity, batch_sharding(mesh))  # each device builds its block
    buckets = bucket_sizes(len(slots), engine.bucket_ratio, shards)
    results: dict[int, MapResult] = {}
    step_time: dict[tuple[int, int], float] = {}
    seen: set[tuple[int, int]] = set()
    bar = tqdm(total=n_maps, desc=f"N={n_robots}", unit="map", disable=not progress, file=sys.stderr)

    while True:
        solved, iters, count = jax.device_get((trees.solved, trees.iterations, trees.count))
        elapsed = time.perf_counter() - t_start
        timed_out = time_limit is not None and elapsed >= time_limit
        prefix_now = prefix_for(int(max(count)), capacity, config.tier_base)
        for s, m in enumerate(slots):
            if live[s] and (solved[s] or iters[s] >= budget_of[m] or count[s] >= capacity or timed_out):
                live[s] = False
                block, local = (trees, jnp.int32(s)) if mesh is None else slot_block(trees, s)
                host = jax.device_get(_take_slot(block, local, prefix_now))
                results[m] = _finish(instances[m], host, elapsed, budget_of[m], capacity, seed, keep_trees)
                bar.update(1)
        active = [s for s in range(len(slots)) if live[s]]
        if not active:
            break
        # Re-pack into the smallest bucket that holds the unfinished maps.
        size = min(b for b in buckets if b >= len(active))
        if size < len(slots):
            if log:
                log(f"planner: re-packing {len(active)} unfinished maps from a batch of {len(slots)} into {size}")
            index = active + [active[0]] * (size - len(active))
            gather = jnp.asarray(index)
            budgets = jnp.asarray([budget_of[slots[s]] for s in active] + [0] * (size - len(active)), jnp.int32)
            if mesh is None:
                trees, problems, keys = _gather(trees, gather), _gather(problems, gather), _gather(keys, gather)
                if moving is not None:
                    moving = _gather(moving, gather)
            else:
                trees, problems, keys, moving = gather_batch((trees, problems, keys, moving), gather, mesh)
                budgets = shard_batch(budgets, mesh)
            slots = [slots[s] for s in index]
            live = [True] * len(active) + [False] * (size - len(active))
            active = list(range(len(active)))
            count, iters = count[index], iters[index]
        # Chunk: a few calls of S static steps, within the tier, the budgets and the time left.
        steps = engine.steps_per_call
        max_count = int(max(count[s] for s in active))
        prefix = prefix_for(max_count + steps, capacity, config.tier_base)
        shape = (len(slots), prefix)
        calls = 1  # the first call of a new shape also compiles
        if shape in step_time:
            calls = int(engine.chunk_seconds / max(step_time[shape] * steps, 1e-9))
            if time_limit is not None:
                calls = min(calls, int((time_limit - elapsed) / max(step_time[shape] * steps, 1e-9)))
        room = (prefix - max_count) // steps if prefix < capacity else calls
        left = -(-max(budget_of[slots[s]] - int(iters[s]) for s in active) // steps)
        calls = max(1, min(calls, room, left, engine.max_chunk_steps // steps))
        t0 = time.perf_counter()
        for _ in range(calls):  # dispatched asynchronously; one sync below
            trees = run_chunk(trees, problems, keys, budgets, config, steer_fn, distance_fn, moving,
                              prefix=prefix, num_steps=steps, mesh=mesh)
        trees.count.block_until_ready()
        if shape in seen:
            step_time[shape] = (time.perf_counter() - t0) / (calls * steps)
        seen.add(shape)
        bar.set_postfix(nodes=int(np.sum(count[active])), B=len(slots), P=prefix, refresh=False)
    bar.close()
    return [results[m] for m in range(n_maps)]


def plan_instances(
    instances: Sequence[Instance],
    config: PlannerConfig,
    *,
    steer_fn: Optional[SteerFn] = None,
    distance_fn: Optional[DistanceFn] = None,
    seed: int = 0,
    time_limit: Optional[float] = None,
    max_iterations: Optional[int] = None,
    batch: int = 100,
    progress: bool = True,
    engine: EngineConfig = EngineConfig(),
    keep_trees: bool = True,
    log: Optional[Callable[[str], None]] = None,
) -> list[MapResult]:
    """Plan every instance; returns one :class:`MapResult` per instance, in input order.

    Maps are grouped by robot count (first appearance order) and split into batches of at
    most ``batch``; each batch gets ``time_limit`` seconds of wall clock from its start and
    each map at most ``max_iterations`` expansions. ``config``'s betas select the variant
    (see :func:`ldh_jax.planner.bind_variant`); a beta > 0 needs its heuristic.
    ``log`` receives one-line notes (the memory estimate); by default they go to stderr
    when ``progress`` is on.
    """
    if batch < 1:
        raise ValueError("batch must be >= 1")
    if log is None and progress:
        log = functools.partial(print, file=sys.stderr)
    groups: dict[int, list[int]] = {}
    for i, inst in enumerate(instances):
        groups.setdefault(inst.num_robots, []).append(i)
    parts = [idx[lo:lo + batch] for idx in groups.values() for lo in range(0, len(idx), batch)]
    for part in parts:  # refuse before planning anything
        check_memory(len(part), instances[part[0]].num_robots,
                     padded_obstacles([instances[i] for i in part], engine), config, engine, None)
    out: list[Optional[MapResult]] = [None] * len(instances)
    for part in parts:
        res = plan_batch([instances[i] for i in part], config, steer_fn=steer_fn, distance_fn=distance_fn,
                         seed=seed, time_limit=time_limit, max_iterations=max_iterations, engine=engine,
                         progress=progress, keep_trees=keep_trees, log=log)
        for i, r in zip(part, res):
            out[i] = r
    return out
