"""The search tree: one frozen pytree of fixed-capacity arrays, plus size classes.

A tree has capacity ``C``; slots ``[0, count)`` hold live nodes, slot ``ROOT_INDEX`` is
the start. Shapes below are for one map; the engine stacks trees with a leading map axis
``B`` (``states: [B, C, N, 4]``). The same class carries host copies (numpy arrays cut to
``count``) in the planner's results, for plotting and path extraction.

``table`` is a coordinate-major copy of every float a node holds, ``[6N + 3, C]``: per
slot its state (4N rows, robot by robot), time, control (2N), duration and cost
(:func:`table_rows`). The step reads nodes only from it: the nearest-node scan reads its
first 4N + 1 rows as contiguous vectors along the node axis (several times faster on
CPU than striding through ``[C, N, 4]``), and the new node's column is written first and
read back for every other buffer's write. XLA would otherwise fuse the gathers of old rows
into the other buffers' writes and copy whole buffers each step to keep the old values
(two ~4 MB copies of the states per step at 8 robots and 30k slots). Every tree the
planner grows has a table; host copies in results do not (:func:`without_caches`).

With the node table a tree may keep its *goal list* (``goal_near``, ``goal_dist``): the k
nodes nearest the goal under the nearest-node metric of a goal target, updated as each node
is inserted (:func:`ldh_jax.planner.ahead.with_goal_list`), so that searching ahead needs no
scan for the goal targets; and the weighted squared norms of its nodes' states (``norms``),
which each search-ahead pass would otherwise recompute for every live node.

A tree may also carry per-node caches of the learned heads' set encodings
(``steer_cache``, ``distance_cache``, see :func:`ldh_jax.planner.rrt.with_caches`); they
are None when a head is not cached, and are left out of host copies.

Nearest-neighbour search reads the node table tile by tile up to its last live tile, with a
traced trip count (:func:`ldh_jax.planner.nearest.live_scan`), so a step costs O(live nodes)
and not O(C), and one compiled kernel serves every tree size. :func:`tier_sizes` (1k, 4k,
16k, ... then C) gives the engine's size classes, by which it times steps and cuts the
trees it reads back.
"""

from __future__ import annotations

from typing import ClassVar, Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


@struct.dataclass
class Tree:
    states: jax.Array  # [C, N, 4] robot states [x, y, vx, vy]
    times: jax.Array  # [C] time of the node [s]
    parents: jax.Array  # [C] int32 parent slot; NO_PARENT for the root and empty slots
    controls: jax.Array  # [C, N, 2] control of the edge into the node [m/s^2]
    durations: jax.Array  # [C] duration of the edge into the node [s]
    costs: jax.Array  # [C] cost-to-come sum_i ||u^i||^2 dt along the path
    count: jax.Array  # [] int32 live nodes
    iterations: jax.Array  # [] int32 expansions attempted
    solved: jax.Array  # [] bool, a node reached the goal set
    goal_node: jax.Array  # [] int32 slot of the first goal node, NO_NODE until solved
    solved_at: jax.Array  # [] int32 the iteration (1, 2, ...) that reached the goal set, 0 until solved
    first_rollout: jax.Array  # [] int32 how the root's goal rollout (policy extensions) ended: FIRST_ROLLOUT's index
    steps: jax.Array  # [] int32 nodes the policy extensions wrote: the work the engine's step budget bounds
    table: Optional[jax.Array] = None  # [6N + 3, C] coordinate-major node table (table_rows); None in host copies
    steer_cache: Optional[jax.Array] = None  # [C, N, W_s] H_s's set encodings per node; None: not cached
    distance_cache: Optional[jax.Array] = None  # [C, N, W_d] H_d's set encodings per node; None: not cached
    goal_near: Optional[jax.Array] = None  # [k] int32 the goal's k nearest live slots, by (distance, slot); None: not kept
    goal_dist: Optional[jax.Array] = None  # [k] their distances under the goal metric (+inf past the live nodes)
    norms: Optional[jax.Array] = None  # [C] nearest.state_norms of the nodes' table columns; None: not kept
    goal_rolled: Optional[jax.Array] = None  # [C] bool: the policy's rollout toward the goal from the node is in the tree

    ROOT_INDEX: ClassVar[int] = 0
    NO_PARENT: ClassVar[int] = -1
    NO_NODE: ClassVar[int] = -1
    # first_rollout: none (no policy extensions, or not run yet), the goal set reached, a rejected step, its length run out.
    FIRST_NONE: ClassVar[int] = 0
    FIRST_SOLVED: ClassVar[int] = 1
    FIRST_COLLISION: ClassVar[int] = 2
    FIRST_TIMEOUT: ClassVar[int] = 3

    @property
    def capacity(self) -> int:
        return self.states.shape[-3]

    @property
    def num_robots(self) -> int:
        return self.states.shape[-2]


def init_tree(start: jax.Array, capacity: int) -> Tree:
    """An empty tree of ``capacity`` slots rooted at ``start`` [N, 4] (one map)."""
    n = start.shape[0]
    states = jnp.zeros((capacity, n, 4), start.dtype).at[Tree.ROOT_INDEX].set(start)
    return Tree(
        states=states,
        table=node_table(states, *(jnp.zeros((capacity,) + s, start.dtype) for s in ((), (n, 2), (), ()))),
        times=jnp.zeros((capacity,), start.dtype),
        parents=jnp.full((capacity,), Tree.NO_PARENT, jnp.int32),
        controls=jnp.zeros((capacity, n, 2), start.dtype),
        durations=jnp.zeros((capacity,), start.dtype),
        costs=jnp.zeros((capacity,), start.dtype),
        count=jnp.asarray(1, jnp.int32),
        iterations=jnp.asarray(0, jnp.int32),
        solved=jnp.asarray(False),
        goal_node=jnp.asarray(Tree.NO_NODE, jnp.int32),
        solved_at=jnp.asarray(0, jnp.int32),
        first_rollout=jnp.asarray(Tree.FIRST_NONE, jnp.int32),
        steps=jnp.asarray(0, jnp.int32),
    )


FIRST_ROLLOUT = ("", "solved", "collision", "timeout")  # Tree.first_rollout's names, as results.csv writes them


def tree_nbytes(num_robots: int, capacity: int) -> int:
    """Bytes of one map's tree, derived from the shapes :func:`init_tree` builds."""
    shapes = jax.eval_shape(lambda s: init_tree(s, capacity), jax.ShapeDtypeStruct((num_robots, 4), jnp.float32))
    return sum(int(np.prod(s.shape)) * s.dtype.itemsize for s in jax.tree.leaves(shapes))


def cache_nbytes(num_robots: int, capacity: int, width: int) -> int:
    """Bytes of one map's encoding cache of ``width`` floats per robot and node (float32)."""
    return capacity * num_robots * width * 4


def table_rows(num_robots: int) -> dict:
    """The rows of each field in a node table: {field: slice}."""
    n = num_robots
    return {"states": slice(0, 4 * n), "times": slice(4 * n, 4 * n + 1), "controls": slice(4 * n + 1, 6 * n + 1),
            "durations": slice(6 * n + 1, 6 * n + 2), "costs": slice(6 * n + 2, 6 * n + 3)}


def table_column(x, t, u, dt, cost) -> jax.Array:
    """One node's table column [6N + 3] from its state [N, 4], time, control [N, 2], duration and cost."""
    scalars = jnp.stack([jnp.asarray(t, x.dtype), jnp.asarray(dt, x.dtype), jnp.asarray(cost, x.dtype)])
    return jnp.concatenate([x.reshape(-1), scalars[:1], u.reshape(-1), scalars[1:]])


def node_table(states, times, controls, durations, costs) -> jax.Array:
    """The node table [..., 6N + 3, C] of node buffers [..., C, ...] (inverse of :func:`table_fields`)."""
    lead = states.shape[:-2]
    parts = [states.reshape(*lead, -1), times[..., None], controls.reshape(*lead, -1), durations[..., None],
             costs[..., None]]
    return jnp.swapaxes(jnp.concatenate(parts, axis=-1), -1, -2)


def table_fields(table: jax.Array, idx, num_robots: int) -> dict:
    """The fields of the nodes ``idx`` (an int, or [K] ints) of one map's table [6N + 3, C].

    {"states": [..., N, 4], "times": [...], "controls": [..., N, 2], "durations": [...], "costs": [...]}.
    """
    col = table[:, idx]
    col = col if col.ndim == 1 else col.T  # [F] or [K, F]
    lead, rows = col.shape[:-1], table_rows(num_robots)
    return {"states": col[..., rows["states"]].reshape(*lead, num_robots, 4), "times": col[..., rows["times"]][..., 0],
            "controls": col[..., rows["controls"]].reshape(*lead, num_robots, 2),
            "durations": col[..., rows["durations"]][..., 0], "costs": col[..., rows["costs"]][..., 0]}


def without_caches(tree: Tree) -> Tree:
    """The tree without its encoding caches, node table, goal list and norms (what host copies and results carry)."""
    return tree.replace(steer_cache=None, distance_cache=None, table=None, goal_near=None,
                        goal_dist=None, norms=None, goal_rolled=None)


def tier_sizes(capacity: int, base: int, growth: int = 2) -> tuple[int, ...]:
    """Sizes base, g*base, g^2*base, ... below capacity, then capacity itself (g = ``growth``; the
    engine's size classes, :func:`ldh_jax.planner.engine.size_class`)."""
    tiers, p = [], base
    while p < capacity:
        tiers.append(p)
        p *= growth
    return tuple(tiers) + (capacity,)


def prefix_for(needed: int, capacity: int, base: int, growth: int = 2) -> int:
    """The smallest of :func:`tier_sizes` that covers ``needed`` slots (capped at capacity)."""
    needed = min(needed, capacity)
    return next(p for p in tier_sizes(capacity, base, growth) if p >= needed)


def path_to(tree: Tree, node: int) -> np.ndarray:
    """Host-side slot indices root -> node, following parent pointers of a numpy tree."""
    parents = np.asarray(tree.parents)
    path = [int(node)]
    while parents[path[-1]] != Tree.NO_PARENT:
        path.append(int(parents[path[-1]]))
        if len(path) > len(parents):
            raise ValueError("parent pointers contain a cycle")
    return np.asarray(path[::-1])
