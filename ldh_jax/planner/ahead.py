"""Searching ahead: the nearest nodes of a map's next T iterations, found in one pass.

With ``run_chunk(..., ahead=T)`` (:mod:`ldh_jax.planner.rrt`), the targets of a map's next
T iterations depend only on its key and iteration count, so :func:`look_ahead` draws them before the
T steps and finds each one's nearest nodes among those already in the tree in one pass
(:func:`ldh_jax.planner.nearest.nearest_ahead`: one matrix product for all T, then exact
distances for the candidates). Each step then scans only the nodes added since, and a
step whose candidates the bound could not certify scans the whole tree. The pass draws the
steps' other random numbers too (:func:`ldh_jax.planner.sampling.iteration_draws`, from the
same keys). The steps get the same targets, random numbers and nearest nodes as without it,
so the trees are the same (tested).

What a pass reads besides the node table, kept by the tree as nodes are inserted: the
goal's k nearest nodes (:func:`with_goal_list`, for the goal targets) and the nodes' state
norms (:func:`with_norms`, for the bound).
"""

from __future__ import annotations

import functools
import math
from typing import Optional

import jax
import jax.numpy as jnp
from flax import struct

from ldh_jax.planner import nearest
from ldh_jax.planner.config import PlannerConfig
from ldh_jax.core.lazy import only_if
from ldh_jax.planner.sampling import iteration_draws
from ldh_jax.planner.tree import Tree, table_rows
from ldh_jax.instances.problem import Problem


def search_points(tree: Tree) -> jax.Array:
    """The node table's search rows, state and time: [4N + 1, C]."""
    rows = table_rows(tree.num_robots)
    return tree.table[rows["states"].start: rows["times"].stop]


def search_columns(tree: Tree, start, width: int = 1) -> jax.Array:
    """The search rows (state and time) of table columns [start, start + width): [4N + 1, width].

    One dynamic slice of rows and columns (a start past the table reads its last columns): a
    static row slice under a dynamic column slice made XLA:CPU's cost model see the whole
    [4N + 1, C] rows and split a small per-step read over threads (seen in the compiled HLO
    at 32k slots, not at 2k).
    """
    rows = table_rows(tree.num_robots)
    first, last = rows["states"].start, rows["times"].stop
    return jax.lax.dynamic_slice(tree.table, (jnp.int32(first), start), (last - first, width))


def goal_scan(tree: Tree, goal: jax.Array, config: PlannerConfig, k: int):
    """The goal's k nearest live slots, by (distance, slot): (distances [k], slots [k]).

    A goal target has no time (lambda_t = 0 makes the time term 0, whatever t_rand is).
    """
    return nearest.live_scan(tree.table, tree.count, goal, 0.0, 0.0, config.velocity_weight, k)


def with_goal_list(tree: Tree, problem: Problem, config: PlannerConfig, k: int) -> Tree:
    """The tree (one map, with a node table) keeping its goal list: the goal's k nearest nodes, by one scan.

    Each accepted node then enters the list as it is inserted
    (:func:`ldh_jax.planner.rrt.expand`), so the list is always what the scan would give, and
    :func:`look_ahead` takes the goal targets' nodes from it instead of scanning the tree once
    per pass.
    """
    dist, slots = goal_scan(tree, problem.goal, config, k)
    return tree.replace(goal_near=slots, goal_dist=dist)


def with_norms(tree: Tree, config: PlannerConfig) -> Tree:
    """The tree (one map, with a node table) keeping its nodes' state norms (:func:`nearest.state_norms`).

    Each inserted node's norm is written as it is inserted (:func:`ldh_jax.planner.rrt.expand`),
    and :func:`look_ahead` reads them instead of computing them over the live nodes per pass.
    """
    return tree.replace(norms=nearest.state_norms(search_points(tree), config.velocity_weight))


def add_norm(tree: Tree, slot, config: PlannerConfig) -> Tree:
    """The kept norms with the node just written at ``slot`` (C: none, dropped)."""
    norm = nearest.state_norms(search_columns(tree, slot), config.velocity_weight)  # [1]
    return tree.replace(norms=tree.norms.at[jnp.reshape(slot, (1,))].set(norm, mode="drop"))


def add_to_goal_list(tree: Tree, goal: jax.Array, slot, config: PlannerConfig) -> Tree:
    """The goal list with the node just written at ``slot`` (C: none); its distance as the scan computes it."""
    col = search_columns(tree, slot)  # slot C reads the last column: its distance is replaced by +inf below
    d = nearest.block_distance(col, goal, 0.0, 0.0, config.velocity_weight)  # [1], bit for bit the scan's
    d = jnp.where(slot < tree.capacity, d, jnp.inf)
    # The new slot is above every listed one: top_k's ties go to the listed nodes, as the scan's do.
    dd, ss = jnp.concatenate([tree.goal_dist, d]), jnp.concatenate([tree.goal_near, jnp.reshape(slot, (1,))])
    neg, pos = jax.lax.top_k(-dd, tree.goal_near.shape[-1])
    return tree.replace(goal_dist=-neg, goal_near=ss[pos].astype(jnp.int32))


@struct.dataclass
class Ahead:
    """The targets of one map's next T iterations and their nearest nodes then in the tree (:func:`look_ahead`)."""

    x_rand: jax.Array  # [T, N, 4]
    t_rand: jax.Array  # [T]
    is_goal: jax.Array  # [T] bool
    dist: jax.Array  # [T, k] the k smallest distances among slots [0, count), by (distance, slot); +inf past them
    slots: jax.Array  # [T, k] int32 their slots
    exact: jax.Array  # [T] bool: False where the step must scan the whole tree instead
    count: jax.Array  # [] int32 the tree's count when these were found
    draws: dict  # {name: [T, ...]}: the steps' other random numbers (sampling.iteration_draws)


def pass_rows(steps: int, goal_bias: float) -> int:
    """The rows of a search-ahead pass of ``steps`` targets when a share ``goal_bias`` of them is the goal.

    A goal target takes its list from one scan per pass (:func:`look_ahead`), so the pass
    needs rows only for the others: their expected number plus one standard deviation,
    rounded to a multiple of 8 (a matrix product of 49 rows was slower than one of 48
    here). Past that many in one pass, the rest are scanned by their steps.
    """
    mu = min(max(float(goal_bias), 0.0), 1.0)
    want = steps * (1.0 - mu) + math.sqrt(steps * mu * (1.0 - mu))
    return int(min(steps, max(8, 8 * round(want / 8))))


def ahead_steps(trees: Tree, requested: int, nodes_per_step: int = 1) -> int:
    """The look-ahead a batch of trees can use: ``requested``, or 0 where the step cannot search ahead."""
    usable = trees.capacity >= requested * min(nodes_per_step, WINDOW_PER_STEP)
    return requested if requested > 1 and usable else 0


def look_ahead(tree: Tree, problem: Problem, key: jax.Array, config: PlannerConfig, k: Optional[int], *,
               steps: int, learned: tuple[bool, bool] = (False, False),
               rows: Optional[int] = None) -> Ahead:
    """Alg. 1 (1) and the metric part of (2) for the next ``steps`` iterations of one map, in one pass.

    The targets are those :func:`ldh_jax.planner.rrt.expand` would draw at iterations ``tree.iterations + j``
    (the iteration count of a map that is still active); the nearest nodes are over the
    live slots as the tree is now. The steps' other random numbers are drawn too
    (:func:`ldh_jax.planner.sampling.iteration_draws`; ``learned``: which heads' mixing coins).
    ``rows`` < ``steps``: the pass searches for the first ``rows`` targets that are not the goal (in step order), and
    the steps of any others are not certified (they scan; see :func:`pass_rows`).
    """
    its = tree.iterations + jnp.arange(steps, dtype=jnp.int32)
    x_rand, t_rand, is_goal, draws = jax.vmap(lambda i: iteration_draws(key, i, problem, config, learned))(its)
    lambda_t = jnp.where(is_goal, 0.0, config.lambda_t)
    k = 1 if k is None else k
    # The table itself, not its search rows (search_points): a slice would be copied every pass. Its
    # rows 0 to 4N are the states and times (table_rows), all that the search reads.
    points = tree.table
    if rows is None or rows >= steps:
        dist, slots, exact = nearest.nearest_ahead(points, tree.count, x_rand, t_rand, lambda_t,
                                                    config.velocity_weight, k, norms=tree.norms)
    else:  # the goal targets' rows would be wasted: the pass gets the first `rows` others
        pick = jnp.argsort(is_goal, stable=True)[:rows]  # non-goal steps first, in step order
        d, s, e = nearest.nearest_ahead(points, tree.count, x_rand[pick], t_rand[pick], lambda_t[pick],
                                         config.velocity_weight, k, norms=tree.norms)
        dist = jnp.full((steps, k), jnp.inf, d.dtype).at[pick].set(d)
        slots = jnp.zeros((steps, k), s.dtype).at[pick].set(s)
        exact = jnp.zeros((steps,), bool).at[pick].set(e)  # the steps left out scan
    # A goal target ignores time, and a tree holds many nodes at nearly the same state, so
    # the bound rarely certifies it; but it is the same target every time: the tree's goal
    # list (with_goal_list) holds its nodes, or else one exact scan serves all of them.
    # The scan slices the tree inside: a slice passed to only_if would be copied every pass.
    if tree.goal_near is not None and tree.goal_near.shape[-1] == k:
        goal_d, goal_s = tree.goal_dist, tree.goal_near
    else:
        goal_d, goal_s = only_if(jnp.any(is_goal), functools.partial(goal_scan, config=config, k=k),
                                 tree, problem.goal)
    dist = jnp.where(is_goal[:, None], goal_d[None], dist)
    slots = jnp.where(is_goal[:, None], goal_s[None], slots)
    exact = exact | is_goal
    return Ahead(x_rand=x_rand, t_rand=t_rand, is_goal=is_goal, dist=dist, slots=slots, exact=exact,
                 count=tree.count, draws=draws)


WINDOW_PER_STEP = 32  # with several nodes per step, a pass's steps scan at most this many new nodes each


def window_of(steps: int, config: PlannerConfig) -> int:
    """The new nodes that the steps of a pass of ``steps`` scan (static): T of one node each, or T * min(L, 32)."""
    return steps * min(config.nodes_per_step, WINDOW_PER_STEP)


def window_exact(tree: Tree, ahead: Ahead, config: PlannerConfig) -> jax.Array:
    """Whether the nodes added since the pass all lie in the window :func:`nearest_since` scans ([] bool)."""
    return tree.count - ahead.count <= window_of(ahead.t_rand.shape[0], config)


def nearest_since(tree: Tree, ahead: Ahead, j, x_rand, t_rand, lambda_t, config: PlannerConfig, k: int):
    """The k nearest from step j's look-ahead list and the nodes added since it was made.

    The scan covers the first ``window_of(T, config)`` nodes added since; the step's list is
    exact only if no more were added (:func:`window_exact`), else the step scans the tree.
    """
    window = window_of(ahead.t_rand.shape[0], config)
    start = jnp.minimum(ahead.count, tree.capacity - window)  # a static-size slice that stays in the buffer
    fresh = start + jnp.arange(window, dtype=jnp.int32)
    block = search_columns(tree, start, window)
    d = nearest.block_distance(block, x_rand, t_rand, lambda_t, config.velocity_weight)
    d = jnp.where((fresh >= ahead.count) & (fresh < tree.count), d, jnp.inf)
    # Older nodes first, each part in (distance, slot) order: top_k's ties go to the lower slot.
    dd, ss = jnp.concatenate([ahead.dist[j], d]), jnp.concatenate([ahead.slots[j], fresh])
    neg, pos = jax.lax.top_k(-dd, k)
    # Past the live nodes the scan gives slots that are not nodes (>= count): so does this.
    cand = jnp.where(jnp.isfinite(neg), ss[pos], jnp.minimum(tree.count, tree.capacity - 1))
    return cand[0], cand
