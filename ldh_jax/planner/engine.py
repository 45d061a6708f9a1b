"""The batched driver: many maps per call, chunked jitted expansion, budgets, re-packing.

:func:`plan_instances` groups maps by robot count into batches of at most
``PlanOptions.batch`` maps. Each batch grows its B trees in lock-step with
:func:`ldh_jax.planner.rrt.run_chunk`. The state between chunks is one :class:`Batch`
(device trees and problems, host slot table) and one :class:`Ledger` (per-map budgets and
accounts); :func:`plan_batch` repeats four named steps:

* ``_collect``: finish the maps that are solved or out of a budget (iterations, capacity,
  their own time, the batch's time) and read each one's tree to the host, once;
* ``_repack``: move the unsolved maps into a smaller bucket (B, B/r, B/r^2, ..., 1) when
  enough have finished, so solved maps stop costing, with a bounded number of shapes;
* ``_schedule``: pick the chunk's size class and length (calls of
  ``EngineConfig.steps_per_call`` static steps, about ``chunk_seconds`` long, within every
  budget); calls are dispatched without waiting, so the host syncs once per chunk;
* ``_run``: run the chunk and time it without compilation.

Nearest search: ``EngineConfig.nn`` picks a mode of :mod:`ldh_jax.planner.search`, one
interface for the memory estimate, the trees' preparation in ``_open`` and each chunk's
static query arguments in ``_run``; every mode gives the same nearest nodes, so the same plans.

Encoding caches: when a heuristic is a split learned head (:class:`ldh_jax.learned.types.SplitHead`)
and ``EngineConfig.node_cache`` is on, ``_open`` gives the trees a per-node cache of its set
encodings (:func:`ldh_jax.planner.rrt.with_caches`) if the batch fits the memory limit with
it (:func:`cache_plan`; otherwise a log line says it is off). The plans are the same either
way; results and host trees never carry the caches.

Accounting: a chunk's wall time, less the compilation inside it, is shared by the maps
live in it on each device; a map's sum of shares is its ``map_seconds``, and
``PlanOptions.time_limit`` bounds it: a map stops when its next call, at the pace of its
last chunk, would end past the limit (:meth:`Ledger.out_of_time`). A call's policy extensions are bounded
too: the ledger fits a chunk's time as a call's fixed work plus a node's cost times the most nodes a map's
extensions wrote (``Tree.steps``), and the next chunk's kernel stops every extension at the nodes the
tightest map's time left pays for after the calls' fixed work (:mod:`ldh_jax.planner.ledger`;
an H_s pick past the cap takes ApproxSteer's edge), so a call of goal rollouts at 64
robots cannot run seconds past the share. A map's first chunk has no rate yet: it runs its root rollout
whole. Under iteration budgets no cap applies and the plans are those of an unbounded call. Alone on one
device a map's share is the wall clock
it used; in a batch of B on a machine that batching does not speed up, each map gets about
the same share for the same work. Compilation (new shapes, re-packs) is reported apart.

Per-map results do not depend on the batch: every map has its own RNG stream derived
from ``(seed, map name)``, and a map's expansions depend only on that stream. With
``max_iterations`` budgets the results are therefore identical for a seed whatever the
batch or device count; time budgets depend on the machine.

Devices: with ``EngineConfig.devices`` > 1 local devices (default: all), the map axis of
trees, problems, keys, budgets and moving obstacles is laid out over a 1-D mesh
(:mod:`ldh_jax.core.distributed`) and each device steps its own block of maps under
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
from typing import Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import SingleDeviceSharding
from tqdm.auto import tqdm

from ldh_jax.core.distributed import (
    batch_sharding, gather_batch, local_mesh, num_shards, pad_batch, padded_size, replicate, shard_batch, slot_block,
)
from ldh_jax.core.errors import check_interrupt
from ldh_jax.core.seeding import map_key
from ldh_jax.learned.guidance import timed_fields
from ldh_jax.learned.policy import as_pytree
from ldh_jax.planner.config import EngineConfig, PlannerConfig, PlanOptions, plan_options
from ldh_jax.planner.heuristics import DistanceFn, SteerFn
from ldh_jax.planner.ledger import INT32_MAX, Ledger, live_per_device
from ldh_jax.exact.moving import MovingObstacles
from ldh_jax.planner.rrt import cacheable, planning_problem, run_chunk, with_caches
from ldh_jax.planner.memory import (  # noqa: F401 (re-exported: the engine's interface)
    PlannerMemoryError, check_memory, estimate_memory, fitting_batch, padded_obstacles,
)
from ldh_jax.planner.search import NearestSearch, search_for
from ldh_jax.core.timing import Clock, compile_seconds
from ldh_jax.planner.tree import (
    FIRST_ROLLOUT, Tree, init_tree, path_to, prefix_for, without_caches,
)
from ldh_jax.instances.problem import Instance, Problem, stack_problems
from ldh_jax.instances.solution import Solution

# Size classes of a batch's largest tree: 1k, 4k, 16k, ... nodes, then the capacity. They are not
# compiled shapes (one kernel serves every tree size): the scheduler measures a step's time per
# class, a finished tree is read back cut to its class, and the search ahead engages by class.
SIZE_BASE, SIZE_GROWTH = 1024, 4


def size_class(nodes: int, capacity: int) -> int:
    """The size class of a tree of ``nodes`` nodes (capped at the capacity)."""
    return prefix_for(nodes, capacity, SIZE_BASE, SIZE_GROWTH)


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
    map_seconds: float  # this map's share [s]: sum over its chunks of chunk time / live maps on its device
    compile_seconds: float  # compilation [s] in its batch from the start until it finished (not in map_seconds)
    cost: float  # sum_i sum_k ||u_k^i||^2 dt_k (nan when unsolved)
    makespan: float  # seconds (nan when unsolved)
    solution: Optional[Solution]
    tree: Optional[Tree]
    partial: Optional[Solution] = None  # what an unsolved run did plan (success: false), if any
    solution_iteration: int = 0  # the iteration (1, 2, ...) that reached the goal set; 0 when unsolved
    first_rollout: str = ""  # how the root's goal rollout ended (policy extensions): tree.FIRST_ROLLOUT's names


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


@functools.partial(jax.jit, static_argnames=("prefix",))
def _take_slot(trees: Tree, slot: jax.Array, prefix: int) -> Tree:
    """One map's tree, cut to ``prefix`` slots (one compile per shape, not per slot)."""
    return jax.tree.map(lambda a: a[slot, :prefix] if a.ndim > 1 else a[slot], trees)


@jax.jit
def _gather(tree, index: jax.Array):
    return jax.tree.map(lambda a: a[index], tree)


@functools.partial(jax.jit, static_argnames=("capacity", "sharding", "rolled"))
def _init_trees(starts: jax.Array, capacity: int, sharding, rolled: bool = False) -> Tree:
    """Empty trees [B, C, ...] created in place on the devices of ``sharding``; ``rolled``: with
    the per-node flags of goal rollouts (:func:`ldh_jax.planner.rrt.expand` with policy extensions)."""
    trees = jax.vmap(init_tree, in_axes=(0, None))(starts, capacity)
    if rolled:
        trees = trees.replace(goal_rolled=jnp.zeros_like(trees.parents, dtype=bool))
    return jax.lax.with_sharding_constraint(trees, sharding)


def solution_of(tree: Tree, meta: Optional[dict] = None) -> Optional[Solution]:
    """The root-to-goal plan of a solved host tree, or None."""
    if not bool(tree.solved):
        return None
    path = path_to(tree, int(tree.goal_node))
    states = np.asarray(tree.states)[path]
    return Solution.from_joint(states, np.asarray(tree.controls)[path[1:]], np.asarray(tree.durations)[path[1:]],
                               success=True, meta=meta)


@dataclasses.dataclass(frozen=True)
class Batch:
    """The state of one batched call between chunks. ``B`` = slots (a bucket size).

    Slot s holds map ``slots[s]``; idle slots (device padding, or a bucket larger than the
    unfinished maps) repeat a real map, have ``live`` False and an iteration budget of 0.
    """

    trees: Tree  # [B, C, ...] on the devices
    problems: Problem  # [B, ...] on the devices
    keys: jax.Array  # [B] per-map base keys
    budgets: jax.Array  # [B, 2] int32 iteration budgets and step caps on the devices (Ledger.budgets)
    moving: Optional[MovingObstacles]  # [B, ...] or None
    slots: np.ndarray  # [B] int, the map held by each slot
    live: np.ndarray  # [B] bool, a real map that has not finished
    count: np.ndarray  # [B] int, nodes per tree at the last collect
    iters: np.ndarray  # [B] int, expansions per tree at the last collect

    def live_per_device(self, shards: int) -> np.ndarray:
        """[B] the number of live maps in the device block of each slot (blocks of B / shards)."""
        return live_per_device(self.live, shards)


def _finish(inst: Instance, host: Tree, wall: float, budget: int, capacity: int, options: PlanOptions,
            map_seconds: float, compiled: float) -> MapResult:
    nodes, iters = int(host.count), int(host.iterations)
    host = jax.tree.map(lambda a: np.asarray(a)[:nodes] if np.ndim(a) else np.asarray(a), host)
    sol = solution_of(host, meta={"planner": "ldh_jax.planner", "seed": options.seed, "iterations": iters,
                                  "nodes": nodes})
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
        nodes=nodes, wall_time=wall, map_seconds=map_seconds, compile_seconds=compiled,
        cost=sol.computed_cost if sol else math.nan, makespan=sol.makespan if sol else math.nan, solution=sol,
        tree=host if options.keep_trees else None, solution_iteration=int(host.solved_at) if sol else 0,
        first_rollout=FIRST_ROLLOUT[int(host.first_rollout)],
    )


def _partial(fn):
    """Heuristics as pytrees: pytrees (Partials, heads, a head behind the safety layer) pass, plain functions
    get wrapped."""
    return None if fn is None else as_pytree(fn)


def cache_plan(batch: int, num_robots: int, num_obstacles: int, config: PlannerConfig, engine: EngineConfig,
               fns: tuple, log: Optional[Callable[[str], None]]) -> tuple[bool, bool]:
    """Which of (steer_fn, distance_fn) get a per-node encoding cache.

    Split heads do, when ``engine.node_cache`` is on and the batch with the caches fits the
    memory limit; otherwise the heads run on full observations (same results, slower),
    and ``log`` says so.
    """
    want = tuple(engine.node_cache and fn is not None and cacheable(fn) for fn in fns)
    if config.extend_steps > 0:
        # Extensions run H_s on full observations (a steer cache would go unread), and a distance
        # cache would encode every node of every extension: about what the K candidates cost uncached.
        want = (False, False)
    width = sum(fn.encoding_width for fn, on in zip(fns, want) if on)
    if not width:
        return (False, False)
    need, limit = estimate_memory(batch, num_robots, num_obstacles, config, engine, width) / 1e9, engine.memory_gb()
    if need <= limit:
        return want
    if log:
        log(f"planner: node encoding cache off: B={batch} x N={num_robots} x C={config.capacity} with it would need "
            f"{need:.3g} GB (limit {limit:.3g} GB); heads run on full observations (same results)")
    return (False, False)


@functools.partial(jax.jit, static_argnames=("cache",))
def attach_caches(trees: Tree, problems: Problem, config: PlannerConfig, fns: tuple, cache: tuple[bool, bool]) -> Tree:
    """Trees [B, C, ...] with the encoding caches of the heads marked in ``cache``, roots filled."""
    heads = [fn if on else None for fn, on in zip(fns, cache)]
    return jax.vmap(with_caches, in_axes=(0, 0, None, None, None))(trees, problems, config, *heads)


def _open(instances, config: PlannerConfig, ledger: Ledger, options: PlanOptions, fns: tuple, moving, mesh,
          n_obs: int, cache: tuple[bool, bool], search: NearestSearch) -> tuple[Batch, tuple]:
    """The first bucket: every map in a slot, padded to a multiple of the device count.

    ``cache``: which of the heads get per-node encoding caches (:func:`cache_plan`).
    ``search``: the nearest-search mode, which prepares the trees (:mod:`ldh_jax.planner.search`).
    """
    n = len(instances)
    size = padded_size(n, mesh)
    slots = np.concatenate([np.arange(n), np.zeros(size - n, np.int64)])  # pads repeat map 0
    live = np.arange(size) < n
    # Built on the host and placed in one transfer: eager jnp work here would compile a small
    # program per array shape, in every process. Committed to their devices from the first call,
    # as every later call's arguments are (a chunk's trees come back committed where any argument
    # was, e.g. a loaded head's parameters): a first call with other placements would compile the
    # same kernel again.
    problems = planning_problem(stack_problems([instances[m] for m in slots], n_obs, host=True))
    if config.guidance is not None:
        # Each map's fields are host work for that map: its time pays for them (a padding slot repeats map 0).
        problems, seconds = timed_fields(problems, config.guidance)
        ledger.spent[slots[live]] += seconds[live]
    keys = jnp.stack([map_key(options.seed, instances[m].name) for m in slots])
    budgets = ledger.budgets(slots, live)
    sharding = SingleDeviceSharding(jax.local_devices()[0]) if mesh is None else batch_sharding(mesh)
    problems, keys, budgets = jax.device_put((problems, keys, budgets), sharding)
    if moving is not None:
        moving = jax.device_put(pad_batch(moving, size), sharding)
    fns = replicate(fns, mesh)  # e.g. heads restored onto device 0
    rolled = config.extend_steps > 0 and fns[0] is not None  # which nodes' goal rollouts a tree holds (rrt._expand_segment)
    trees = _init_trees(problems.start, config.capacity, sharding, rolled)  # each device builds its block
    if any(cache):
        trees = attach_caches(trees, problems, config, fns, cache)
    trees = search.prepare(trees, problems, config, 1 if fns[1] is None else config.k_nearest)
    zeros = np.zeros(size, np.int64)
    return Batch(trees, problems, keys, budgets, moving, slots, live, zeros, zeros), fns


def _collect(batch: Batch, instances, ledger: Ledger, config: PlannerConfig, options: PlanOptions, clock: Clock,
             mesh) -> tuple[Batch, list[tuple[int, MapResult]]]:
    """Finish the maps that are solved or out of a budget; read each one's tree to the host once."""
    solved, iters, count = jax.device_get((batch.trees.solved, batch.trees.iterations, batch.trees.count))
    elapsed = clock.elapsed()
    maps = batch.slots
    out_of_time = options.batch_time_limit is not None and elapsed >= options.batch_time_limit
    done = batch.live & (solved | (iters >= ledger.iterations[maps]) | (count >= config.capacity)
                         | ledger.out_of_time(maps) | out_of_time)
    size = size_class(int(count.max()), config.capacity)
    finished = []
    for s in np.flatnonzero(done):
        t0, w0 = time.perf_counter(), time.time()
        trees = without_caches(batch.trees)  # the caches are the planner's, not part of a result
        block, local = (trees, np.int32(s)) if mesh is None else slot_block(trees, int(s))
        host = jax.device_get(_take_slot(block, local, size))
        m = int(maps[s])
        # Reading its tree back is this map's host work (a first read of a shape compiles: that is apart).
        ledger.spent[m] += max(0.0, time.perf_counter() - t0 - compile_seconds(w0, time.time()))
        finished.append((m, _finish(instances[m], host, elapsed, int(ledger.iterations[m]), config.capacity, options,
                                    float(ledger.spent[m]), clock.compiled())))
    return dataclasses.replace(batch, live=batch.live & ~done, count=count, iters=iters), finished


def _repack(batch: Batch, buckets: Sequence[int], ledger: Ledger, mesh, log) -> Batch:
    """Move the live maps into the smallest bucket that holds them (no-op if that is this one)."""
    live = np.flatnonzero(batch.live)
    size = min(b for b in buckets if b >= len(live))
    if size == len(batch.slots):
        return batch
    if log:
        log(f"planner: re-packing {len(live)} unfinished maps from a batch of {len(batch.slots)} into {size}")
    index = np.concatenate([live, np.full(size - len(live), live[0])])
    slots, keep = batch.slots[index], np.arange(size) < len(live)
    moved = (batch.trees, batch.problems, batch.keys, batch.moving)
    moved = _gather(moved, index) if mesh is None else gather_batch(moved, index, mesh)
    budgets = _place(ledger.budgets(slots, keep), mesh)
    return Batch(*moved[:3], budgets, moved[3], slots, keep, batch.count[index], batch.iters[index])


def _place(budgets: np.ndarray, mesh) -> jax.Array:
    """Host budgets [B, 2] onto the devices, laid out as the batch is."""
    return jax.device_put(budgets, jax.local_devices()[0]) if mesh is None else shard_batch(budgets, mesh)


def _capped(batch: Batch, ledger: Ledger, mesh, shards: int, calls: int) -> Batch:
    """The batch with its maps' step caps for a next chunk of ``calls`` calls (:meth:`Ledger.step_caps`); no
    transfer while no chunk has written extension nodes under a time limit (iteration budgets: never)."""
    if not ledger.capped(batch.slots, batch.live):
        return batch
    return dataclasses.replace(batch, budgets=_place(ledger.budgets(batch.slots, batch.live, shards, calls), mesh))


def _schedule(batch: Batch, ledger: Ledger, step_time: dict, clock: Clock, options: PlanOptions,
              config: PlannerConfig, engine: EngineConfig, shards: int) -> tuple[int, int]:
    """The next chunk's size class (:func:`size_class` of its largest tree) and number of calls of S static steps.

    A chunk stays within the size class (whose step time it measured), the iteration
    budgets, about ``chunk_seconds``, the batch's time left and every live map's time
    left: a map's share of a chunk is the chunk's time over the live maps on its device.
    """
    steps = engine.steps_per_call
    live = np.flatnonzero(batch.live)
    most = int(batch.count[live].max())
    # The most nodes one call adds; with several per step (policy extensions), a guess: one full
    # iteration plus 16 nodes a step.
    grown = steps if config.nodes_per_step == 1 else min(steps * config.nodes_per_step, config.nodes_per_step + 16 * steps)
    size = size_class(most + grown, config.capacity)
    room = (size - most) // grown if size < config.capacity else INT32_MAX
    left = -(-int((ledger.iterations[batch.slots[live]] - batch.iters[live]).max()) // steps)
    calls = min(room, left, engine.max_chunk_steps // steps)
    per_step = step_time.get((len(batch.slots), size))
    if per_step is None:
        return size, 1  # the first call in a new class: its step time is unknown (a new batch size also compiles)
    maps = batch.slots[live]
    time_left = (ledger.seconds[maps] - ledger.spent[maps]) * batch.live_per_device(shards)[live]
    seconds = min(engine.chunk_seconds, float(time_left.min()))
    if options.batch_time_limit is not None:
        seconds = min(seconds, options.batch_time_limit - clock.elapsed())
    return size, max(1, min(calls, int(seconds / max(per_step * steps, 1e-9))))


def _run(batch: Batch, config: PlannerConfig, fns: tuple, size: int, calls: int, steps: int, mesh,
         search: NearestSearch) -> tuple[Batch, float, np.ndarray]:
    """``calls`` calls of ``steps`` expansions, dispatched without waiting; one sync at the end.

    Returns the new batch, the chunk's wall time without compilation [s] and the trees' ``Tree.steps`` [B].
    """
    t0, w0 = time.perf_counter(), time.time()
    trees, query = batch.trees, search.chunk_args(size)
    for _ in range(calls):
        trees = run_chunk(trees, batch.problems, batch.keys, batch.budgets, config, *fns, batch.moving,
                          num_steps=steps, mesh=mesh, **query)
    written = np.asarray(jax.device_get(trees.steps))  # the sync: the last call's output
    wall = time.perf_counter() - t0
    return dataclasses.replace(batch, trees=trees), max(0.0, wall - compile_seconds(w0, time.time())), written


def _ignore(*_) -> None:
    pass


def plan_batch(instances: Sequence[Instance], config: PlannerConfig, options: Optional[PlanOptions] = None, *,
               steer_fn: Optional[SteerFn] = None, distance_fn: Optional[DistanceFn] = None,
               log: Optional[Callable[[str], None]] = None, on_result: Callable[[int, MapResult], None] = _ignore,
               budgets: Optional[Sequence[int]] = None, seconds: Optional[Sequence[float]] = None,
               moving: Optional[MovingObstacles] = None, **overrides) -> list[MapResult]:
    """Plan one batch of maps with the same robot count, all in lock-step.

    ``options`` (or its fields as keyword ``overrides``) set seed and budgets; ``budgets``
    and ``seconds`` give each map its own iteration and time limit (capped by the options').
    ``moving``: batched moving obstacles ``[B, ...]``. ``on_result(index, result)``: as each map finishes.
    """
    options = plan_options(options, **overrides)
    engine = call_length(options.engine, config, instances[0].num_robots)
    mesh, fns = local_mesh(engine.devices), (_partial(steer_fn), _partial(distance_fn))
    check_heuristics(config.check(), *fns)
    n_obs, shards = padded_obstacles(instances, engine), num_shards(mesh)
    n_robots = instances[0].num_robots
    cache = cache_plan(len(instances), n_robots, n_obs, config, engine, fns, log)
    width = sum(fn.encoding_width for fn, on in zip(fns, cache) if on)
    check_memory(len(instances), n_robots, n_obs, config, engine, log, width)
    ledger, clock = Ledger.of(len(instances), options, budgets, seconds), Clock()
    search = search_for(engine, config)
    batch, fns = _open(instances, config, ledger, options, fns, moving, mesh, n_obs, cache, search)
    buckets = bucket_sizes(len(batch.slots), engine.bucket_ratio, shards)
    step_time: dict[tuple[int, int], float] = {}  # (B, size class) -> seconds per step, compilation excluded
    results: dict[int, MapResult] = {}
    bar = tqdm(total=len(instances), desc=f"N={instances[0].num_robots}", unit="map", disable=not options.progress,
               file=sys.stderr)
    while True:
        check_interrupt()  # a Ctrl-C that a callback swallowed still ends the call here
        batch, finished = _collect(batch, instances, ledger, config, options, clock, mesh)
        for m, res in finished:
            results[m] = res
            bar.update(1)
            on_result(m, res)
        if not batch.live.any():
            break
        batch = _repack(batch, buckets, ledger, mesh, log)
        size, calls = _schedule(batch, ledger, step_time, clock, options, config, engine, shards)
        batch = _capped(batch, ledger, mesh, shards, calls)
        batch, work, written = _run(batch, config, fns, size, calls, engine.steps_per_call, mesh, search)
        ledger.charge(batch, work, shards, calls, written)
        step_time[(len(batch.slots), size)] = work / (calls * engine.steps_per_call)
        bar.set_postfix(nodes=int(batch.count[batch.live].sum()), B=len(batch.slots), size=size, refresh=False)
    bar.close()
    return [results[m] for m in range(len(instances))]


CALL_ROBOT_STEPS = 256  # with policy extensions: steps per call at most this over the robot count


def call_length(engine: EngineConfig, config: PlannerConfig, num_robots: int) -> EngineConfig:
    """``engine`` resolved for the backend, its steps per call (and the search ahead's) shortened for crowds.

    A map's budget is checked between calls, and an iteration with a policy extension costs up to L_g
    policy steps of every robot: at the backend's 64 iterations per call, a 64- or 128-robot call can take
    a second, past a map's time share. Where the steps per call are the backend's (not set by hand), they
    are at most ``CALL_ROBOT_STEPS / N`` (4 robots: the backend's 64; 16: 16; 64: 4; 128: 2), a power of two,
    and a pass of the search ahead covers one call. The plans are the same (a map's draws depend only on its
    iteration numbers), and a kernel is compiled per steps per call as before.
    """
    resolved = engine.resolved()
    if engine.steps_per_call is not None or config.nodes_per_step <= 1:
        return resolved
    steps = resolved.steps_per_call
    while steps > 1 and steps * num_robots > CALL_ROBOT_STEPS:
        steps //= 2
    if steps == resolved.steps_per_call:
        return resolved
    return dataclasses.replace(resolved, steps_per_call=steps, ahead_steps=min(resolved.ahead_steps, steps))


def check_heuristics(config: PlannerConfig, steer_fn, distance_fn) -> None:
    """Raise ValueError when a beta > 0 has no heuristic to call."""
    if config.beta_s > 0 and steer_fn is None:
        raise ValueError("beta_s > 0 needs a steer_fn (see ldh_jax.planner.bind_variant)")
    if config.beta_d > 0 and distance_fn is None:
        raise ValueError("beta_d > 0 needs a distance_fn (see ldh_jax.planner.bind_variant)")


def plan_instances(
    instances: Sequence[Instance],
    config: PlannerConfig,
    options: Optional[PlanOptions] = None,
    *,
    steer_fn: Optional[SteerFn] = None,
    distance_fn: Optional[DistanceFn] = None,
    log: Optional[Callable[[str], None]] = None,
    on_result: Optional[Callable[[int, MapResult], None]] = None,
    **overrides,
) -> list[MapResult]:
    """Plan every instance; returns one :class:`MapResult` per instance, in input order.

    Maps are grouped by robot count (first appearance order) and split into batches of at
    most ``options.batch``, fewer where the memory limit needs it (:func:`fitting_batch`). Each
    map gets ``time_limit`` seconds of its own share of the machine and at most
    ``max_iterations`` expansions; each batch at most
    ``batch_time_limit`` seconds of wall clock. ``config``'s betas select the variant (see
    :func:`ldh_jax.planner.bind_variant`); a beta > 0 needs its heuristic. ``log`` receives
    one-line notes (the memory estimate); by default they go to stderr when ``progress`` is
    on. ``on_result(index, result)`` runs as each map finishes (index into ``instances``).
    """
    options = plan_options(options, **overrides)
    if options.batch < 1:
        raise ValueError("batch must be >= 1")
    if log is None and options.progress:
        log = functools.partial(print, file=sys.stderr)
    groups: dict[int, list[int]] = {}
    for i, inst in enumerate(instances):
        groups.setdefault(inst.num_robots, []).append(i)
    parts = []
    for idx in groups.values():
        size = fitting_batch([instances[i] for i in idx], min(options.batch, len(idx)), config, options.engine, log)
        parts += [idx[lo:lo + size] for lo in range(0, len(idx), size)]
    for part in parts:  # refuse before planning anything
        check_memory(len(part), instances[part[0]].num_robots,
                     padded_obstacles([instances[i] for i in part], options.engine), config, options.engine, None)
    out: list[Optional[MapResult]] = [None] * len(instances)
    for part in parts:
        done = _ignore if on_result is None else (lambda k, r, part=part: on_result(part[k], r))
        res = plan_batch([instances[i] for i in part], config, options, steer_fn=steer_fn, distance_fn=distance_fn,
                         log=log, on_result=done)
        for i, r in zip(part, res):
            out[i] = r
    return out
