"""The nearest-node search modes behind one interface: what the engine asks of a mode.

A mode (``EngineConfig.nn``) answers three questions, so that the engine never branches
on which mode runs:

* memory: the bytes it adds to each tree (:meth:`NearestSearch.tree_nbytes`) and to a
  batch's transient work (:meth:`NearestSearch.work_nbytes`), for the memory estimate;
* preparation: what it attaches to fresh trees before the first chunk (:meth:`NearestSearch.prepare`);
* the query: the static arguments of a chunk by the size class of its largest tree (:meth:`NearestSearch.chunk_args`),
  which :func:`ldh_jax.planner.rrt.run_chunk` passes to each step's search.

Both modes give every step the same nearest nodes (tested), so a seed gives the same trees
under either; they differ only in speed and memory.

* ``brute`` (:class:`Scan`): each step scans the live nodes of the node table.
* ``ahead`` (:class:`SearchAhead`): one pass finds the nearest nodes of the next T steps
  (:mod:`ldh_jax.planner.ahead`), each step scans only the nodes added since; the trees
  keep their goal list and state norms, which the pass reads.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Optional

import jax

from ldh_jax.planner.ahead import pass_rows, with_goal_list, with_norms
from ldh_jax.planner.config import EngineConfig, PlannerConfig
from ldh_jax.planner.tree import Tree
from ldh_jax.instances.problem import Problem

AHEAD_ARRAYS = 3  # [T, capacity] float arrays the search ahead may hold at once (cross terms, bounds, a temporary)


@dataclasses.dataclass(frozen=True)
class Scan:
    """The brute-force scan: nothing kept, nothing prepared, step by step."""

    def tree_nbytes(self, num_robots: int, config: PlannerConfig) -> int:
        return 0

    def work_nbytes(self, batch: int, num_robots: int, config: PlannerConfig) -> int:
        return 0

    def prepare(self, trees: Tree, problems: Problem, config: PlannerConfig, k: int) -> Tree:
        return trees

    def chunk_args(self, size: int) -> dict:
        return {"ahead": 0, "ahead_rows": None}


@dataclasses.dataclass(frozen=True)
class SearchAhead:
    """Searching ``steps`` steps ahead once the size class reaches ``min_prefix``; ``rows`` per pass
    for the targets that are not the goal (None: :func:`ldh_jax.planner.ahead.pass_rows`)."""

    steps: int
    min_prefix: int
    rows: Optional[int]
    goal_bias: float

    def tree_nbytes(self, num_robots: int, config: PlannerConfig) -> int:
        return config.capacity * 4  # the kept state norms (ahead.with_norms); a goal list is k slots

    def work_nbytes(self, batch: int, num_robots: int, config: PlannerConfig) -> int:
        bounds = batch * config.capacity * self.steps * 4 * AHEAD_ARRAYS
        # and the T steps' targets and random numbers (sampling.iteration_draws: ApproxSteer's controls the most)
        draws = batch * self.steps * (config.num_controls * num_robots * 2 + num_robots * 4 + 8) * 4
        return bounds + draws

    def prepare(self, trees: Tree, problems: Problem, config: PlannerConfig, k: int) -> Tree:
        return _attach_goal_lists(trees, problems, config, k)

    def chunk_args(self, size: int) -> dict:
        if size < self.min_prefix:
            return {"ahead": 0, "ahead_rows": None}
        rows = self.rows if self.rows is not None else pass_rows(self.steps, self.goal_bias)
        return {"ahead": self.steps, "ahead_rows": rows}


NearestSearch = Scan | SearchAhead


def search_for(engine: EngineConfig, config: PlannerConfig) -> NearestSearch:
    """The search mode of ``engine`` (resolved for the backend where ``nn`` is None).

    Below a capacity of ``ahead_min_prefix`` no tree reaches the size class where the search
    ahead engages, so such trees scan: they keep no goal list or norms, and the memory estimate
    holds no pass arrays for them (the same plans either way).
    """
    nn = engine.nn or engine.resolved().nn
    if nn == "ahead" and config.capacity >= engine.ahead_min_prefix:
        return SearchAhead(engine.ahead_steps, engine.ahead_min_prefix, engine.ahead_rows, config.goal_bias)
    return Scan()


@functools.partial(jax.jit, static_argnames=("k",))
def _attach_goal_lists(trees: Tree, problems: Problem, config: PlannerConfig, k: int) -> Tree:
    """Trees [B, C, ...] keeping their goal lists of the goal's k nearest nodes (:func:`ldh_jax.planner.ahead.with_goal_list`)
    and their nodes' state norms (:func:`ldh_jax.planner.ahead.with_norms`): what searching ahead reads."""
    trees = jax.vmap(with_goal_list, in_axes=(0, 0, None, None))(trees, problems, config, k)
    return jax.vmap(with_norms, in_axes=(0, None))(trees, config)
