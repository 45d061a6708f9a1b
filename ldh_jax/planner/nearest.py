"""The nearest-node metric and its exact searches: the brute-force scan and the search ahead.

The planner's nearest-node rule (Alg. 1 (2)) is the metric
``d(x, t) = state_distance(x, x_rand) + lambda_t |t - t_rand|`` over every live node,
and the K-NN pre-filter of H_d is its K smallest values.

* :func:`scan_smallest` is the brute-force scan over a tree's coordinate-major node table
  (:func:`block_distance` on ``[4N + 1, P]``, then :func:`smallest_k`), and
  :func:`live_scan` the same over the live tiles only, with a traced trip count;
* :func:`nearest_ahead` serves the search ahead (:mod:`ldh_jax.planner.ahead`): the k
  nearest of T targets at once, bounded by matrix products tile by tile up to the last
  live tile and certified, so that a target whose bound cannot certify its list is scanned.

No search has a static tree size: one compiled kernel serves every tree of a capacity.

Exactness: results are ordered by (distance, slot), so the 1-NN is the lowest slot among
equal distances and the K-NN list is what ``lax.top_k`` of the negated distances gives
on the scan (ties to the lower index). Distances are computed by the same operations in
the same order everywhere, so every path gives the same floats bit for bit.
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import jax
import jax.numpy as jnp

from ldh_jax.core.distributed import varying
from ldh_jax.core.lazy import only_if


# Teams up to UNROLL_ROBOTS robots sum the metric over robots in straight-line code; larger ones in a loop
# over blocks of ROBOT_BLOCK robots, each block unrolled: the same additions in the same order, with a trace
# and a kernel that grow with the block, not the team (64 robots traced 64 copies of the per-robot terms at
# every distance call site: at 64 robots, most of the seconds spent tracing and compiling a plan's kernels).
# Every distance goes through robot_sum, so all paths still agree bit for bit; against the straight-line
# code of a large team, a last bit may differ where XLA fuses a square into its addition differently.
UNROLL_ROBOTS = 16
ROBOT_BLOCK = 8


def robot_sum(n: int, step: Callable, slice_robots: Callable, operands, out: jax.ShapeDtypeStruct) -> jax.Array:
    """``acc = step(acc, ops, j)`` for robot 0, 1, ..., n - 1 in order, from ``acc = 0``: an ``out`` array.

    ``operands`` hold the robots' data; ``slice_robots(operands, first, count)`` gives the same for
    robots ``[first, first + count)`` (``first`` may be traced), and ``step`` reads robot ``j`` (static)
    of what it is given. Up to :data:`UNROLL_ROBOTS` robots the sum is unrolled over ``operands``
    themselves; past that, a ``fori_loop`` over blocks of :data:`ROBOT_BLOCK` robots, then the rest.
    """
    if n <= UNROLL_ROBOTS:
        acc = 0.0
        for j in range(n):
            acc = step(acc, operands, j)
        return acc
    full, rest = divmod(n, ROBOT_BLOCK)

    def block(b, acc):
        ops = slice_robots(operands, b * ROBOT_BLOCK, ROBOT_BLOCK)
        for j in range(ROBOT_BLOCK):
            acc = step(acc, ops, j)
        return acc

    # 0 + x is x: the zeros start the same sum as the unrolled 0.0 (varying: under shard_map the
    # carry varies over the maps, as the terms do).
    acc = jax.lax.fori_loop(0, full, block, varying(jnp.zeros(out.shape, out.dtype)))
    if rest:  # the robots after the last whole block
        ops = slice_robots(operands, full * ROBOT_BLOCK, rest)
        for j in range(rest):
            acc = step(acc, ops, j)
    return acc


def state_distance(x: jax.Array, target: jax.Array, velocity_weight) -> jax.Array:
    """Hand-tuned joint metric: x [..., N, 4], target [N, 4] -> [...].

    Euclidean over all robots' positions, with velocity differences scaled by
    ``velocity_weight``. The sum over robots is a sum of per-robot terms along the node axis
    (:func:`robot_sum`), not a reduction over the tiny minor axes: XLA then vectorizes along
    the node axis, which made the nearest-node scan ~30% faster on CPU for N = 4.
    """
    d = x - target
    w2 = velocity_weight**2

    def step(sq, d, i):
        return sq + d[..., i, 0] ** 2 + d[..., i, 1] ** 2 + w2 * (d[..., i, 2] ** 2 + d[..., i, 3] ** 2)

    def robots(d, first, count):
        return jax.lax.dynamic_slice_in_dim(d, first, count, axis=d.ndim - 2)

    return jnp.sqrt(robot_sum(x.shape[-2], step, robots, d, jax.ShapeDtypeStruct(d.shape[:-2], d.dtype)))


def node_distance(states: jax.Array, times: jax.Array, x_rand: jax.Array, t_rand, lambda_t,
                  velocity_weight) -> jax.Array:
    """The nearest-node metric: states [..., N, 4], times [...] -> [...] (the brute-force scan's)."""
    return state_distance(states, x_rand, velocity_weight) + lambda_t * jnp.abs(times - t_rand)


def first_min(v: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The least entry of each row of v [..., M] and its first position: (values [...], positions [...] int32).

    The same as ``argmin`` (ties to the lower position; a row of +inf gives position 0), from
    two plain reductions: XLA:CPU vectorizes a min, while the (value, index) reduction of
    ``argmin`` runs element by element, ~5x slower on rows of a few hundred.
    """
    m = jnp.min(v, axis=-1)
    cols = jnp.arange(v.shape[-1], dtype=jnp.int32)
    pos = jnp.min(jnp.where(v == m[..., None], cols, v.shape[-1]), axis=-1)
    return m, jnp.minimum(pos, v.shape[-1] - 1)  # an all-NaN row matches nothing: position M - 1


SELECT_BLOCK = 128  # the most positions per block of :func:`smallest_k`


def smallest_k(d: jax.Array, k: int) -> tuple[jax.Array, jax.Array]:
    """The k smallest of d [M] by (value, position), ascending: values [k] and positions [k] int32.

    The same as ``-lax.top_k(-d, k)`` (ties to the lower position), in two small steps
    instead of one ``top_k`` over all M: the k blocks of positions with the least minima
    (by (minimum, block)), then ``top_k`` over their members. Exact: an element outside
    those blocks has k block minima before it in (value, position) order.

    Besides being faster for large M, this keeps XLA:CPU from turning a ``top_k`` whose
    first entry is also read on its own (the 1-NN) into a full stable sort of all M,
    which it did for M = 2048 in the planner's step (0.3 ms instead of 5 us). For k = 1
    it is :func:`first_min`.
    """
    if k == 1:  # two plain reductions, no top_k at all
        value, pos = first_min(d)
        return value[None], pos[None]
    m = d.shape[0]
    block = min(SELECT_BLOCK, 2 ** int(math.floor(math.log2(max(1, m // (4 * k))))))
    if block < 8:
        neg, pos = jax.lax.top_k(-d, k)
        return -neg, pos.astype(jnp.int32)
    nb = -(-m // block)
    padded = jnp.concatenate([d, jnp.full((nb * block - m,), jnp.inf, d.dtype)]) if nb * block > m else d
    blocks = padded.reshape(nb, block)
    _, chosen = jax.lax.top_k(-jnp.min(blocks, axis=1), k)  # [k] blocks, by (minimum, block)
    chosen = jnp.sort(chosen)  # members in position order, so top_k's ties go to the lower position
    neg, pos = jax.lax.top_k(-blocks[chosen].reshape(-1), k)
    slots = chosen[pos // block] * block + pos % block
    return -neg, slots.astype(jnp.int32)


def block_distance(block: jax.Array, x_rand: jax.Array, t_rand, lambda_t, velocity_weight) -> jax.Array:
    """:func:`node_distance` on coordinate-major blocks [..., D, L] -> [..., L].

    The same operations in the same order as ``state_distance`` (robot by robot,
    ``x² + y² + w²(vx² + vy²)``), so the two give bit-identical distances.
    """
    w2 = velocity_weight**2

    def step(sq, ops, i):
        block, x_rand = ops
        d = [block[..., 4 * i + c, :] - x_rand[i, c] for c in range(4)]
        return sq + d[0] ** 2 + d[1] ** 2 + w2 * (d[2] ** 2 + d[3] ** 2)

    def robots(ops, first, count):
        block, x_rand = ops
        return (jax.lax.dynamic_slice_in_dim(block, 4 * first, 4 * count, axis=block.ndim - 2),
                jax.lax.dynamic_slice_in_dim(x_rand, first, count, axis=0))

    out = jax.ShapeDtypeStruct(block.shape[:-2] + block.shape[-1:], jnp.result_type(block, x_rand))
    sq = robot_sum(x_rand.shape[0], step, robots, (block, x_rand), out)
    return jnp.sqrt(sq) + lambda_t * jnp.abs(block[..., -1, :] - t_rand)


SCAN_TILE = 1024  # slots per tile of the live scan (:func:`live_scan`)


def scan_smallest(points: jax.Array, count, x_rand: jax.Array, t_rand, lambda_t, velocity_weight,
                  k: int) -> tuple[jax.Array, jax.Array]:
    """The brute-force scan: the k nearest live slots of points [4N + 1, P] (slots < count) by (distance, slot)."""
    d = block_distance(points, x_rand, t_rand, lambda_t, velocity_weight)
    return smallest_k(jnp.where(jnp.arange(points.shape[-1]) < count, d, jnp.inf), k)


def merge_smallest(best: tuple, new: tuple, k: int) -> tuple:
    """The k smallest of two (values [..., k'], slots [..., k']) lists by (value, slot), when every slot
    of ``best`` is below every slot of ``new`` and each list is in (value, slot) order."""
    if k == 1:  # the later list's entry only where strictly less: ties stay with the lower slot
        take = new[0][..., :1] < best[0][..., :1]
        return jnp.where(take, new[0][..., :1], best[0][..., :1]), jnp.where(take, new[1][..., :1], best[1][..., :1])
    vals, slots = jnp.concatenate([best[0], new[0]], axis=-1), jnp.concatenate([best[1], new[1]], axis=-1)
    neg, pos = jax.lax.top_k(-vals, k)  # ties to the lower position: the earlier list, then its order
    return -neg, jnp.take_along_axis(slots, pos, axis=-1)


def fold_live_tiles(reduce, merge, state, count, capacity: int, tile: int, *operands, start: int = 0):
    """``state`` merged with ``reduce(first, width, *operands)`` of each tile that holds a live slot.

    The tiles are ``[first, first + tile)`` for first = start * tile, (start + 1) * tile, ...,
    in a loop whose trip count is the tree's (traced: one kernel for every tree size), then the
    tail ``[full * tile, capacity)`` of a capacity that is not a multiple of the tile, read
    only once a tree reaches it (:func:`ldh_jax.core.lazy.only_if`; ``operands``, the
    arrays it reads, are passed through it so that XLA cannot hoist the work out). Float
    entries of a tail that was not read are +inf, so that a merge passes them over.
    """
    full, tail = divmod(capacity, tile)
    if full > start:
        trips = jnp.minimum((jnp.minimum(count, capacity) + tile - 1) // tile, full)
        state = jax.lax.fori_loop(start, trips, lambda i, st: merge(st, reduce(i * tile, tile, *operands)), state)
    if tail:
        first = full * tile
        reached = count > first
        new = only_if(reached, lambda *ops: reduce(first, tail, *ops), *operands)
        new = jax.tree.map(lambda a: jnp.where(reached, a, jnp.inf) if jnp.issubdtype(a.dtype, jnp.floating) else a,
                           new)
        state = merge(state, new)
    return state


def live_scan(points: jax.Array, count, x_rand: jax.Array, t_rand, lambda_t, velocity_weight, k: int,
              tile: Optional[int] = None) -> tuple[jax.Array, jax.Array]:
    """:func:`scan_smallest` over the live slots only: points [>= 4N + 1, C], read ``tile`` columns at a time.

    The loop's trip count is the tree's (traced): one compiled kernel serves every tree size
    of a capacity, and a step reads the tiles up to the last live one, not the capacity.
    Each tile's columns are sliced from ``points`` itself (rows past 4N + 1 are not read); a
    capacity that is not a multiple of ``tile`` ends in a shorter tail (:func:`fold_live_tiles`).
    The same values and slots as :func:`scan_smallest` on the whole of ``points``, bit for bit
    (the same distances, merged by (distance, slot): :func:`merge_smallest`; the first tile
    starts the choice, so slots past the live nodes are those the whole scan gives).
    ``tile`` defaults to :data:`SCAN_TILE`.
    """
    rows, c = 4 * x_rand.shape[0] + 1, points.shape[-1]
    tile = SCAN_TILE if tile is None else tile
    if c <= tile or k > tile:
        return scan_smallest(points[:rows], count, x_rand, t_rand, lambda_t, velocity_weight, k)

    def one_tile(first, width, points):
        cols = jax.lax.dynamic_slice(points, (0, first), (rows, width))
        d = block_distance(cols, x_rand, t_rand, lambda_t, velocity_weight)
        vals, pos = smallest_k(jnp.where(first + jnp.arange(width) < count, d, jnp.inf), min(k, width))
        return vals, first + pos

    merge = lambda best, new: merge_smallest(best, new, k)
    return fold_live_tiles(one_tile, merge, one_tile(0, tile, points), count, c, tile, points, start=1)


# --- The search of several iterations at once ------------------------------------------
#
# A step's target depends only on the map's key and the iteration number, so the targets
# of the next T iterations are known before any of them runs. ``nearest_ahead`` finds the
# k nearest of all T among the nodes already in the tree in one pass: the cross terms of
# the squared distances are one [T, 4N] x [4N, P] matrix product (a GEMM reads each node
# once for all T targets, where the scan reads it once per target), which gives a lower
# bound of every node's distance; the nodes of least bound (for the 1-NN, the nodes of the
# blocks of least bound) then get their exact distances from :func:`block_distance`. Nodes
# inserted during the T steps are scanned by each step itself (at most T - 1), and a step
# whose bound could not certify its k nearest scans the whole tree as before (``exact``
# False), so every step gets what the scan gives.

AHEAD_EXTRA = 16  # k > 1: candidates beyond k whose exact distance a target gets
AHEAD_BLOCK = 64  # k = 1: consecutive slots per block of the pass's selection
AHEAD_EXTRA_BLOCKS = 1  # k = 1: blocks beyond the first whose nodes get exact distances
AHEAD_TILE = 4096  # k = 1: slots per tile of the pass's bounds (0: the whole prefix at once; 2048 was slower here)
_U = 2.0**-24  # float32 unit roundoff
AHEAD_REL = 1e-5  # relative shrink of a bound: covers the rounding of the exact expression (~(4N + 5) u)


def ahead_slack(num_robots: int) -> float:
    """E / (sqrt(|x|^2) + sqrt(|s|^2))^2: a bound on the rounding of the expanded squared distance.

    ``|x|^2 - 2 x.s + |s|^2`` in float32, each term a sum of 4N products, is within
    ``gamma_(4N+1) (|x|^2 + 2|x.s| + |s|^2) + 2u (...)`` of the true value (a dot product's
    standard bound, whatever the summation order a GEMM uses), and ``|x.s| <= |x||s|``.
    Doubled for the rounding of the norms themselves.
    """
    return 2.0 * (4 * num_robots + 4) * _U * (1.0 + 1e-3)


def fewest(v: jax.Array, b: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The b smallest entries of each row of v [T, M] by (value, position): (positions [T, b], values [T, b], rest [T]).

    ``rest`` is the smallest value left out (+inf if none). One :func:`first_min` per pick,
    unrolled (b is small): on XLA:CPU this is several times faster than ``lax.top_k`` over a
    few hundred entries per row, and than ``argmin`` in a loop. Past the finite entries a
    row repeats positions, with value +inf.
    """
    cols = jnp.arange(v.shape[1], dtype=jnp.int32)
    pos, val = [], []
    for _ in range(b):
        m, j = first_min(v)
        pos.append(j)
        val.append(m)
        v = jnp.where(cols[None, :] == j[:, None], jnp.inf, v)
    return jnp.stack(pos, axis=1), jnp.stack(val, axis=1), jnp.min(v, axis=1)


def block_minima(lb: jax.Array, block: int) -> jax.Array:
    """The least entry of each run of ``block`` columns of lb [T, M]: [T, ceil(M / block)]."""
    t_n, m = lb.shape
    full = m // block
    minima = jnp.min(lb[:, : full * block].reshape(t_n, full, block), axis=2)
    if m > full * block:  # a short last block, reduced on its own: padding lb would copy all of it
        minima = jnp.concatenate([minima, jnp.min(lb[:, full * block:], axis=1, keepdims=True)], axis=1)
    return minima


def _metric_weights(num_robots: int, velocity_weight, lambda_t) -> jax.Array:
    """Per-coordinate scale of the metric [4N + 1]: 1 on positions, ``velocity_weight`` on velocities, lambda_t on time."""
    per_robot = jnp.stack([1.0, 1.0, velocity_weight, velocity_weight])
    return jnp.concatenate([jnp.tile(per_robot, num_robots), jnp.reshape(jnp.maximum(lambda_t, 1e-3), (1,))])


def state_norms(points: jax.Array, velocity_weight) -> jax.Array:
    """The weighted squared norms of nodes' states, ``sum w^2 x^2`` [P], of points [4N + 1, P] (the time row ignored).

    What :func:`nearest_ahead` needs of every node; a tree can keep them as nodes are
    inserted (:func:`ldh_jax.planner.ahead.with_norms`), so that a pass does not recompute them.
    """
    n = (points.shape[0] - 1) // 4
    w2 = _metric_weights(n, velocity_weight, 1.0)[:-1].astype(points.dtype) ** 2  # [4N]
    x = points[: 4 * n]
    # A product: as a reduction over the major axis XLA:CPU is ~30x slower, and as an
    # elementwise sum of rows it is fused into (recomputed by) the pass's [T, P] bound.
    return jnp.matmul(w2[None], x * x, precision=jax.lax.Precision.HIGHEST)[0]


def nearest_ahead(points: jax.Array, count: jax.Array, x_rand: jax.Array, t_rand: jax.Array, lambda_t: jax.Array,
                  velocity_weight, k: int, extra: Optional[int] = None, block: int = AHEAD_BLOCK,
                  norms: Optional[jax.Array] = None, tile: Optional[int] = None):
    """The k nearest of slots [0, count) to each of T targets, certified: (dist [T, k], slots [T, k], exact [T]).

    ``points`` [D, C]: rows 0 to 4N the nodes' states and times (the node table itself
    serves; rows past them are ignored). x_rand [T, N, 4], t_rand [T], lambda_t [T].
    Ordered by (distance, slot), as the scan orders them; distances are
    :func:`block_distance`'s, bit for bit. Entries past the live nodes are +inf.
    ``exact[t]`` is False where a node without an exact distance might still be nearer
    than the k-th found: that target must be scanned.

    Which nodes get exact distances: for k = 1, all nodes of the ``1 + extra`` blocks of
    ``block`` slots with the least bounds (default :data:`AHEAD_EXTRA_BLOCKS`); for k > 1,
    the ``k + extra`` nodes of least bound (default :data:`AHEAD_EXTRA`). Each was the
    faster of the two at its k in the planner's step on this project's CPU (4 robots,
    30k nodes): a few argmins over block minima beat ``lax.top_k`` for the 1-NN, while
    for k = 10 the k + 1 blocks' exact distances cost more than the two top_k.

    ``norms`` [C]: the nodes' :func:`state_norms`, if kept (any float32 evaluation of them
    is within the bound's rounding allowance, so the same nodes certify either way).

    ``tile`` (default :data:`AHEAD_TILE`; 0: the whole capacity as one tile): the bounds are
    made ``tile`` slots at a time and each tile is reduced at once to its candidates (the
    least bounds of its blocks, or of its nodes), merged into the pass's running choice;
    the loop's trip count is the tree's (traced), so one kernel serves every tree size and
    a pass reads only the tiles up to the last live one. A capacity that is not a multiple
    of the tile ends in a shorter tail tile, read only when the tree reaches it. Each tile's
    columns are sliced from ``points`` itself (a slice of the search rows would be copied
    every pass), and its ``[T, tile]`` products and bounds stay in the cache: a ``[T, P]``
    array costs about 0.4 ms per pass over it on this project's CPU at T = 48 and P = 32k.
    """
    t_n, n = x_rand.shape[:2]
    c, rows = points.shape[-1], 4 * n + 1
    w2 = _metric_weights(n, velocity_weight, 1.0)[:-1].astype(points.dtype) ** 2  # [4N]
    s = x_rand.reshape(t_n, 4 * n)
    sw, ns = s * w2, jnp.sum(w2 * s * s, axis=1)  # [T, 4N], [T]
    rns, slack = jnp.sqrt(ns), ahead_slack(n)
    norms = state_norms(points[:rows], velocity_weight) if norms is None else norms  # [C]

    def bounds(first, width, points, norms):
        """The lower bounds [T, width] of the nodes of slots [first, first + width) (+inf where dead)."""
        cols = jax.lax.dynamic_slice(points, (0, first), (rows, width))
        nx = jax.lax.dynamic_slice_in_dim(norms, first, width)
        cross = jnp.matmul(sw, cols[: 4 * n], precision=jax.lax.Precision.HIGHEST)  # [T, width]
        sq = nx[None, :] - 2.0 * cross + ns[:, None]
        err = slack * (jnp.sqrt(nx)[None, :] + rns[:, None]) ** 2
        lb = jnp.sqrt(jnp.maximum(sq - err, 0.0)) + lambda_t[:, None] * jnp.abs(cols[-1][None, :] - t_rand[:, None])
        live = first + jnp.arange(width) < count
        return jnp.where(live[None, :], lb * (1.0 - AHEAD_REL), jnp.inf)

    block = min(block, c)
    tile = AHEAD_TILE if tile is None else tile
    if tile <= 0 or tile >= c or tile % block:
        tile = c  # one tile, its last block possibly short
    nb = -(-c // block)  # blocks of the capacity (the last may be short)

    if k == 1:
        b = min(1 + (AHEAD_EXTRA_BLOCKS if extra is None else extra), nb)

        def reduce(first, width, points, norms):
            """The tile's blocks by least bound: (their least bounds [T, width / block], their numbers)."""
            # A barrier: XLA would fold the first pick's min of the minima into one more full reduction of the bounds.
            minima = jax.lax.optimization_barrier(block_minima(bounds(first, width, points, norms), block))
            ids = jnp.broadcast_to(first // block + jnp.arange(minima.shape[1], dtype=jnp.int32), minima.shape)
            rest = jnp.full(minima.shape[:1], jnp.inf, minima.dtype)  # every block is a candidate
            return varying((minima, ids, rest))  # the constants typed as the bounds are, under shard_map
    else:
        b = min(k + (AHEAD_EXTRA if extra is None else extra), c)

        def reduce(first, width, points, norms):
            """The tile's b nodes of least bound: (bounds [T, b'], slots [T, b'], ascending; a bound [T] of the rest)."""
            lb_m, pos = jax.vmap(smallest_k, in_axes=(0, None))(bounds(first, width, points, norms), min(b, width))
            # A node left out has a bound >= the b-th least (the scan's m-th least, as a bound of the rest).
            rest = lb_m[:, -1] if width > b else jnp.full(lb_m.shape[:1], jnp.inf, lb_m.dtype)
            return varying((lb_m, first + pos, rest))

    def merge(state, new):
        """The b least (bound, number) of the running choice and a tile's; ``rest``: a bound of all left out."""
        vals, ids, rest = state
        v, i = jnp.concatenate([vals, new[0]], axis=1), jnp.concatenate([ids, new[1]], axis=1)
        pos, low, out = fewest(v, b) if k == 1 else _least(v, b)
        return low, jnp.take_along_axis(i, pos, axis=1), jnp.minimum(jnp.minimum(rest, new[2]), out)

    # Fresh constants: typed as varying over the maps under shard_map, as the tiles' merges are.
    state = varying((jnp.full((t_n, b), jnp.inf, points.dtype), jnp.full((t_n, b), nb if k == 1 else c, jnp.int32),
                     jnp.full((t_n,), jnp.inf, points.dtype)))
    low, chosen, rest = fold_live_tiles(reduce, merge, state, count, c, tile, points, norms)

    if k == 1:
        # Whole blocks as windows of consecutive columns (a gather of slices). A short last block's window
        # starts at C - block: its slots below the block's own start belong to the block before.
        chosen = jnp.sort(jnp.where(jnp.isfinite(low), chosen, nb), axis=1)  # blocks with no live node: past the end
        own = chosen * block  # [T, b]
        start = jnp.minimum(own, c - block)
        window = jax.vmap(jax.vmap(lambda at: jax.lax.dynamic_slice(points, (0, at), (rows, block))))(start)
        cols = jnp.moveaxis(window, 2, 1).reshape(t_n, rows, -1)  # [T, 4N + 1, b * block]
        cand = (start[:, :, None] + jnp.arange(block, dtype=jnp.int32)).reshape(t_n, -1)
        owned = (cand >= jnp.repeat(own, block, axis=1)) & (cand < count)
    else:
        cand = jnp.sort(chosen, axis=-1)
        cols = jnp.moveaxis(points[:rows, jnp.minimum(cand, c - 1)], 1, 0)  # [T, 4N + 1, candidates]
        owned = cand < count
    d = jax.vmap(block_distance, in_axes=(0, 0, 0, 0, None))(cols, x_rand, t_rand, lambda_t, velocity_weight)
    d = jnp.where(owned, d, jnp.inf)
    neg, pos = jax.lax.top_k(-d, k)  # [T, k] by (distance, slot): candidates are in slot order
    d, slots = -neg, jnp.take_along_axis(cand, pos, axis=-1)
    # A node without an exact distance has distance >= its bound >= rest.
    exact = (rest > d[:, -1]) | jnp.isinf(rest)
    return d, slots, exact


def _least(v: jax.Array, b: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """:func:`fewest` by ``lax.top_k`` (for the K-NN's node candidates): (positions, values, least left out)."""
    neg, pos = jax.lax.top_k(-v, min(b + 1, v.shape[1]))
    rest = -neg[:, b] if v.shape[1] > b else jnp.full(v.shape[:1], jnp.inf, v.dtype)
    return pos[:, :b].astype(jnp.int32), -neg[:, :b], rest
