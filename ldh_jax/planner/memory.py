"""The planner's memory: what a batch may need at its peak, the limit it must fit, and batch sizes that fit.

:func:`estimate_memory` counts the trees (with any encoding caches), a re-pack's second copy, the nearest
search's arrays and the problems; :func:`check_memory` refuses a batch past ``EngineConfig.memory_gb()`` in
one line, and :func:`fitting_batch` halves a robot count's batch until it fits.
"""

from __future__ import annotations

from typing import Callable, Optional, Sequence

from ldh_jax.core.errors import InputError
from ldh_jax.instances.problem import Instance
from ldh_jax.planner.config import EngineConfig, PlannerConfig
from ldh_jax.planner.search import search_for
from ldh_jax.planner.tree import cache_nbytes, tree_nbytes


class PlannerMemoryError(InputError):
    """The batch would not fit the memory limit; raised before anything is allocated."""


def estimate_memory(batch: int, num_robots: int, num_obstacles: int, config: PlannerConfig,
                    engine: EngineConfig = EngineConfig(), cache_width: int = 0) -> int:
    """Bytes a batch may need at its peak.

    The trees are updated in place (donated), but a re-pack holds the old batch and the
    next bucket at once; the nearest search may materialize its prefix (at most the full
    capacity) per map, and its mode adds what it keeps per tree and its transient work
    (:mod:`ldh_jax.planner.search`; searching ahead holds a few [T, capacity] float arrays per
    map); the problems are small.
    ``cache_width``: the summed encoding widths of the heads whose encodings the trees
    cache (0: none), part of each tree.
    """
    search = search_for(engine, config)
    per_tree = tree_nbytes(num_robots, config.capacity) + cache_nbytes(num_robots, config.capacity, cache_width)
    trees = batch * (per_tree + search.tree_nbytes(num_robots, config))
    repack = trees / max(engine.bucket_ratio, 1)
    prefix = batch * config.capacity * (num_robots * 4 + 2) * 4 + search.work_nbytes(batch, num_robots, config)
    problems = batch * (num_obstacles * 5 + num_robots * 12 + 8) * 4
    return int(trees + repack + prefix + problems)


def padded_obstacles(instances: Sequence[Instance], engine: EngineConfig) -> int:
    """Obstacle slots of a batch: the most boxes, rounded up to ``engine.obstacle_bucket``.

    Padded boxes are masked, so results do not change; rounding keeps batches with
    slightly different box counts on one compiled shape.
    """
    most = max(1, max(inst.num_obstacles for inst in instances))
    return -(-most // engine.obstacle_bucket) * engine.obstacle_bucket


def check_memory(batch, num_robots, num_obstacles, config, engine, log: Optional[Callable[[str], None]],
                 cache_width: int = 0) -> int:
    need = estimate_memory(batch, num_robots, num_obstacles, config, engine, cache_width)
    gb, limit = need / 1e9, engine.memory_gb()
    if log:
        cached = f", encoding cache {cache_width} floats per robot and node" if cache_width else ""
        log(f"planner: memory estimate {gb:.3g} GB for B={batch} maps x N={num_robots} robots x "
            f"C={config.capacity} nodes{cached} (limit {limit:.3g} GB)")
    if gb > limit:
        raise PlannerMemoryError(
            None, "batch",
            f"estimated planner memory {gb:.2f} GB for B={batch}, N={num_robots}, C={config.capacity} exceeds "
            f"the {limit:.3g} GB limit; lower --batch or --capacity",
        )
    return need



def fitting_batch(instances: Sequence[Instance], batch: int, config: PlannerConfig, engine: EngineConfig,
                  log: Optional[Callable[[str], None]]) -> int:
    """The largest batch, at most ``batch`` and halved from it, whose estimate (no encoding caches) fits the
    memory limit; ``log`` says when it is smaller than asked. Per-map results do not depend on the batch."""
    n, boxes, limit = instances[0].num_robots, padded_obstacles(instances, engine), engine.memory_gb()
    size = batch
    while size > 1 and estimate_memory(size, n, boxes, config, engine) / 1e9 > limit:
        size = -(-size // 2)
    if size < batch and log:
        log(f"planner: batches of {size} maps of N={n} robots, not {batch}: {batch} would need "
            f"{estimate_memory(batch, n, boxes, config, engine) / 1e9:.3g} GB (limit {limit:.3g} GB)")
    return size
