"""The nearest-node searches: the blocked selection and the search ahead give the scan's nodes, ties included.

The brute-force reference is the planner's own rule: ``argmin`` of the metric over the
live slots (ties to the lowest slot) and ``lax.top_k`` of its negation for the K-NN
pre-filter (ties to the lower index). Trees below are built on a coarse lattice with
duplicated nodes, so exact ties in distance are common.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ldh_jax.generate import generate_maps
from ldh_jax.planner import EngineConfig, PlannerConfig, analytic_heuristics, bind_variant, plan_instances
from ldh_jax.planner.nearest import node_distance

W, LT = 0.3, 0.05


def lattice_tree(rng, capacity, count, n, dup=0.3):
    """States on a 0.5 m / 0.1 m/s lattice, times on a 0.5 s one, ~dup of them repeated."""
    pos = rng.integers(0, 16, (capacity, n, 2)) * 0.5
    vel = rng.integers(-3, 4, (capacity, n, 2)) * 0.1
    states = np.concatenate([pos, vel], -1).astype(np.float32)
    times = (rng.integers(0, 40, capacity) * 0.5).astype(np.float32)
    again = rng.random(capacity) < dup
    src = rng.integers(0, capacity, capacity)
    states[again], times[again] = states[src[again]], times[src[again]]
    states[count:], times[count:] = 0.0, 0.0  # empty slots hold zeros, as init_tree leaves them
    return jnp.asarray(states), jnp.asarray(times)


@functools.partial(jax.jit, static_argnames=("k",))
def brute(states, times, count, x, t, lt, k):
    """Jitted, as in the planner (op-by-op evaluation may round differently from a fused kernel)."""
    d = node_distance(states, times, x, t, lt, W)
    d = jnp.where(jnp.arange(states.shape[0]) < count, d, jnp.inf)
    neg, top = jax.lax.top_k(-d, k)
    return jnp.argmin(d), top, -neg


def points_of(states, times):
    """Nodes coordinate-major, as the node table's search rows: states [C, N, 4], times [C] -> [4N + 1, C]."""
    return jnp.concatenate([states.reshape(states.shape[0], -1), times[:, None]], axis=1).T


def queries(rng, n, m, states, count):
    """Lattice targets (ties), jittered ones, and copies of tree nodes (distance 0)."""
    out = []
    for j in range(m):
        if j % 3 == 0:
            x = states[rng.integers(0, count)]
        else:
            p = rng.integers(0, 16, (n, 2)) * 0.5 + (0 if j % 3 == 1 else rng.normal(0, 0.2, (n, 2)))
            x = jnp.asarray(np.concatenate([p, rng.integers(-3, 4, (n, 2)) * 0.1], -1), jnp.float32)
        out.append((x, float(rng.integers(0, 40) * 0.5), 0.0 if j % 2 else LT))
    return out


def test_unknown_nn_search_is_refused():
    with pytest.raises(ValueError, match="nn must be one of"):
        EngineConfig(nn="kdtree")
    with pytest.raises(ValueError, match="nn must be one of"):
        EngineConfig(nn="index")  # the exact kd index is gone (docs/notes)
    with pytest.raises(ValueError, match="ahead_rows must be >= 1"):
        EngineConfig(nn="ahead", ahead_rows=0)


def _same_plans(a, b):
    for x, y in zip(a, b):
        assert (x.success, x.iterations, x.nodes) == (y.success, y.iterations, y.nodes)
        for name in ("states", "times", "parents", "controls", "durations", "costs"):
            np.testing.assert_array_equal(getattr(x.tree, name), getattr(y.tree, name))


@pytest.mark.parametrize("m", [60, 600, 2048, 6001, 40000])
def test_blocked_selection_matches_argmin_and_top_k_ties_included(m):
    # smallest_k replaces argmin (k = 1) and lax.top_k in the brute-force scan; it must order
    # by (value, position) exactly as those do: lattice values (many ties), +inf (dead
    # slots), and sizes below, at and past the blocked path's threshold, not multiples of a block.
    from ldh_jax.planner.nearest import smallest_k

    rng = np.random.default_rng(m)
    f = jax.jit(lambda d: (smallest_k(d, 1)[1][0], *smallest_k(d, 10)))
    ref = jax.jit(lambda d: (jnp.argmin(d), *jax.lax.top_k(-d, 10)))
    for trial in range(6):
        d = (rng.integers(0, 50 if trial % 2 else 4000, m) * 0.25).astype(np.float32)
        d[rng.random(m) < (0.999 if trial == 5 else 0.2)] = np.inf  # trial 5: fewer than 10 finite
        near, vals, pos = f(jnp.asarray(d))
        want_near, neg, want_pos = ref(jnp.asarray(d))
        assert int(near) == int(want_near)
        np.testing.assert_array_equal(np.asarray(pos), np.asarray(want_pos))
        np.testing.assert_array_equal(np.asarray(vals), -np.asarray(neg))


@pytest.mark.parametrize("n", [1, 4, 16, 21, 64])
def test_the_scans_distances_are_the_metrics_bit_for_bit_at_every_robot_count(n):
    # block_distance (the scan's and the pass's, on the coordinate-major table) and node_distance
    # (state_distance: ApproxSteer's, the brute-force reference) add the robots' squares in one
    # order, so a tie or a nearest node never depends on which of them measured it. Jitted as the
    # planner runs them (XLA:CPU fuses a square and its sum); spread magnitudes, so that an
    # order that rounded differently would show.
    from ldh_jax.planner.nearest import block_distance

    rng = np.random.default_rng(n)
    states = (rng.normal(size=(2, 600, n, 4)) * rng.choice([1e-3, 1.0, 30.0], (2, 600, n, 4))).astype(np.float32)
    times = (rng.random((2, 600)) * 60).astype(np.float32)
    x = rng.normal(size=(n, 4)).astype(np.float32)
    blocks = jax.vmap(points_of)(jnp.asarray(states), jnp.asarray(times))
    for w in (W, 1.7):
        got = jax.jit(jax.vmap(block_distance, in_axes=(0, None, None, None, None)))(blocks, x, 5.0, LT, w)
        want = jax.jit(lambda s, t: node_distance(s, t, x, 5.0, LT, w))(states, times)
        np.testing.assert_array_equal(np.asarray(got).view(np.uint32), np.asarray(want).view(np.uint32))


@pytest.mark.parametrize("n", [17, 64])
def test_teams_past_the_unrolled_size_sum_their_robots_in_a_loop_of_blocks(n):
    # Past UNROLL_ROBOTS the metric sums the robots in a loop over blocks, so that the trace and the
    # kernel do not grow with the team. The sum is the metric's (float64 reference; XLA may fuse a
    # square into its addition, so a last bit may differ from one reference order), and every path
    # agrees with every other bit for bit (test above, at 21 and 64 robots).
    from ldh_jax.planner import nearest

    assert n > nearest.UNROLL_ROBOTS
    rng = np.random.default_rng(n)
    states = (rng.normal(size=(700, n, 4)) * rng.choice([1e-3, 1.0, 30.0], (700, n, 4))).astype(np.float32)
    x = rng.normal(size=(n, 4)).astype(np.float32)
    fn = jax.jit(lambda s, w: nearest.state_distance(s, x, w))
    for w in (W, 1.7):
        d = states.astype(np.float64) - x
        want = np.sqrt(np.sum(d[..., :2] ** 2, axis=(-2, -1)) + w**2 * np.sum(d[..., 2:] ** 2, axis=(-2, -1)))
        np.testing.assert_allclose(np.asarray(fn(states, w)), want, rtol=4 * n * 2.0**-24)
    # The loop is there: the jaxpr holds one block of per-robot terms and the rest, not n of them.
    jaxpr = jax.make_jaxpr(lambda s: nearest.state_distance(s, x, W))(states).jaxpr
    assert any(e.primitive.name in ("scan", "while") for e in jaxpr.eqns)
    squares = sum(e.primitive.name == "integer_pow" for e in jaxpr.eqns)
    assert squares == 4 * (n % nearest.ROBOT_BLOCK)  # the robots after the last whole block, unrolled


@pytest.mark.parametrize("capacity, tile, counts", [(1000, 256, (1, 7, 255, 256, 257, 700, 744, 745, 999, 1000)),
                                                     (1024, 256, (3, 512, 513, 1024)), (300, 512, (9, 300))])
def test_the_live_scan_tile_by_tile_is_the_scan_of_the_whole_table_ties_included(capacity, tile, counts):
    # live_scan reads the node table a tile at a time up to the last live tile (the trip count
    # is traced: one kernel for every count) and merges by (distance, slot). It must give the
    # whole table's scan, bit for bit: counts on, before and after tile edges, a capacity that is
    # not a multiple of the tile (it ends in a shorter tail, read once a tree reaches it), one of
    # several whole tiles, one below a tile; fewer live nodes than k; lattice ties.
    from ldh_jax.planner.nearest import live_scan, scan_smallest

    rng = np.random.default_rng(capacity + tile)
    n = 2
    states, times = lattice_tree(rng, capacity, capacity, n)
    points = points_of(states, times)
    tiled = jax.jit(live_scan, static_argnames=("k", "tile"))
    whole = jax.jit(scan_smallest, static_argnames=("k",))
    for count in counts:
        for x, t, lt in queries(rng, n, 6, states, count):
            for k in (1, 10):
                got = tiled(points, count, x, t, lt, W, k=k, tile=tile)
                want = whole(points, count, x, t, lt, W, k=k)
                np.testing.assert_array_equal(np.asarray(got[0]), np.asarray(want[0]))
                np.testing.assert_array_equal(np.asarray(got[1]), np.asarray(want[1]))


@pytest.mark.parametrize("b", [1, 2, 5])
def test_fewest_picks_like_top_k_ties_and_empty_rows_included(b):
    # fewest (the 1-NN's block choice) picks with first_min, a min and the first position
    # holding it: the same (value, position) order as lax.top_k, rows of +inf included.
    from ldh_jax.planner.nearest import fewest

    rng = np.random.default_rng(b)
    v = (rng.integers(0, 6, (9, 37)) * 0.5).astype(np.float32)  # many ties
    v[rng.random(v.shape) < 0.3] = np.inf
    v[3] = np.inf  # a row with no finite entry
    v[4, 2:] = np.inf  # fewer finite entries than picks
    pos, val, rest = jax.jit(fewest, static_argnums=1)(jnp.asarray(v), b)
    neg, want = jax.lax.top_k(-jnp.asarray(v), b + 1)
    finite = np.isfinite(np.asarray(val))
    np.testing.assert_array_equal(np.asarray(val), -np.asarray(neg)[:, :b])
    np.testing.assert_array_equal(np.asarray(pos)[finite], np.asarray(want)[:, :b][finite])
    np.testing.assert_array_equal(np.asarray(rest), -np.asarray(neg)[:, b])


@functools.partial(jax.jit, static_argnames=("k", "block", "tile"))
def _ahead(points, count, x, t, lt, k, block, tile=None):
    from ldh_jax.planner.nearest import nearest_ahead

    return nearest_ahead(points, count, x, t, lt, W, k, block=block, tile=tile)


@pytest.mark.parametrize("tile", [0, 256])
@pytest.mark.parametrize("bound", ["tight", "useless"])
@pytest.mark.parametrize("block", [16, 64])
@pytest.mark.parametrize("n, capacity, count", [(2, 1024, 1000), (4, 3000, 2999), (4, 3000, 600), (3, 512, 7),
                                                (2, 1000, 995)])
def test_searching_ahead_certifies_the_brute_force_nodes_ties_included(n, capacity, count, block, bound, tile,
                                                                        monkeypatch):
    # nearest_ahead finds T targets' k nearest from one matrix product and exact distances
    # of the nodes of least bound (k = 1: of the two blocks of least bound); where it says exact, it must give the
    # scan's nodes and distances (bit for bit, ties to the lower slot). Lattice trees with
    # duplicates, lattice and jittered targets, targets on nodes, lambda_t 0 and not; 7 live
    # nodes: fewer than k; capacities that are not a multiple of the block. A useless bound
    # (the time term alone) picks wrong candidates: whatever it still certifies must be right.
    # tile 256: the bounds tile by tile, the loop stopping at the last live tile (count 1000 of
    # 1024 ends inside the last tile, 7 of 512 inside the first); a capacity that is not a
    # multiple of the tile ends in a tail tile, read only when the tree reaches it (2999 of
    # 3000 does, 600 does not), and 1000 is not a multiple of the block 64 either (the tail's
    # last block is short); 0: the whole capacity as one tile.
    from ldh_jax.planner import nearest

    if bound == "useless":
        monkeypatch.setattr(nearest, "ahead_slack", lambda n: 1e6)
    _ahead.clear_cache()
    rng = np.random.default_rng(capacity)
    states, times = lattice_tree(rng, capacity, count, n)
    qs = queries(rng, n, 24, states, count)
    x = jnp.stack([q[0] for q in qs])
    t = jnp.asarray([q[1] for q in qs], jnp.float32)
    lt = jnp.asarray([q[2] for q in qs], jnp.float32)
    points = points_of(states, times)
    for k in (1, 10):
        d, s, exact = _ahead(points, count, x, t, lt, k=k, block=block, tile=tile)
        if bound == "tight":
            assert np.mean(np.asarray(exact)) >= 0.5, "the bound should certify most targets"
        for j, (xq, tq, lq) in enumerate(qs):
            _, want_s, want_d = brute(states, times, count, xq, tq, lq, k)
            if exact[j]:
                np.testing.assert_array_equal(np.asarray(d[j]), np.asarray(want_d))
                live = np.isfinite(np.asarray(want_d))
                np.testing.assert_array_equal(np.asarray(s[j])[live], np.asarray(want_s)[live])
        if count < k:
            assert not np.isfinite(np.asarray(d)[:, count:]).any()


def test_tiles_of_maps_of_different_sizes_in_one_batch_give_each_maps_own_answer():
    # vmapped over maps, the tile loop's trip count is batched: it runs to the largest tree's
    # last live tile, and a smaller tree must not take bounds from the tiles past its own.
    from ldh_jax.planner.nearest import nearest_ahead

    rng = np.random.default_rng(5)
    n, capacity, counts = 2, 1024, (1000, 300)
    trees = [lattice_tree(rng, capacity, c, n) for c in counts]
    qs = queries(rng, n, 16, trees[0][0], counts[0])
    x = jnp.stack([q[0] for q in qs])
    t = jnp.asarray([q[1] for q in qs], jnp.float32)
    lt = jnp.asarray([q[2] for q in qs], jnp.float32)
    points = jnp.stack([points_of(s, tm) for s, tm in trees])
    one = functools.partial(nearest_ahead, velocity_weight=W, k=1, tile=256)
    batched = jax.jit(jax.vmap(one, in_axes=(0, 0, None, None, None)))(points, jnp.asarray(counts), x, t, lt)
    for b, count in enumerate(counts):
        alone = jax.jit(one)(points[b], count, x, t, lt)
        for got, want in zip(batched, alone):
            np.testing.assert_array_equal(np.asarray(got[b]), np.asarray(want))
        d, s, exact = alone
        for j, (xq, tq, lq) in enumerate(qs):
            if exact[j]:
                _, want_s, want_d = brute(*trees[b], count, xq, tq, lq, 1)
                np.testing.assert_array_equal(np.asarray(d[j]), np.asarray(want_d))
                np.testing.assert_array_equal(np.asarray(s[j]), np.asarray(want_s))


# Each case compiles kernels of its own, so NONE's two options (rows=8, tile=256) share one case:
# under the tight bound both show. A useless bound scans every step, so it has a case of its own.
@pytest.mark.parametrize("variant, bound, rows, tile",
                         [("BOTH", "tight", None, None), ("NONE", "tight", 8, 256),
                          ("BOTH", "useless", None, None), ("BOTH", "tight", 8, None)])
def test_a_seed_gives_the_same_trees_searching_ahead_and_step_by_step(variant, bound, rows, tile, monkeypatch):
    # nn="ahead": one pass finds the nearest nodes of 16 steps; each step adds the nodes
    # inserted since, and scans the whole tree where the list is not certified. A useless
    # bound (a rounding slack so large that every bound is the time term alone) picks
    # wrong candidates and certifies none of them: only the fallback scan keeps the trees.
    # rows=8: a pass has rows for the first 8 non-goal targets of its 16 (the default,
    # ahead.pass_rows, gives 16 at this goal bias), so most passes leave some out, and those
    # steps scan.
    # 40 steps per call: two blocks of 16 and 8 steps one at a time. BOTH with beta_d = 0.5:
    # the 1-NN and the K-NN pre-filter. tile=256: NONE's pass and scans go tile by tile, so the
    # trees pass tile edges during the run (by default one tile covers this capacity); the
    # reference, planned first, reads the table whole.
    from ldh_jax.planner import nearest

    plain = _brute_plans(variant)
    if bound == "useless":
        monkeypatch.setattr(nearest, "ahead_slack", lambda n: 1e6)
    if tile is not None:
        monkeypatch.setattr(nearest, "AHEAD_TILE", tile)
        monkeypatch.setattr(nearest, "SCAN_TILE", tile)
    patched = bound == "useless" or tile is not None
    if patched:
        jax.clear_caches()  # a kernel compiled with the other bound or tile must not be reused
    maps, config, kw = _seed_run(variant)
    ahead = plan_instances(maps, config, engine=EngineConfig(nn="ahead", ahead_steps=16, ahead_min_prefix=0,
                                                           ahead_rows=rows, steps_per_call=40), **kw)
    if patched:
        jax.clear_caches()  # nor may a later test reuse this one's
    assert tile is None or max(r.nodes for r in plain) > 2 * tile, "the trees should pass tile edges"
    _same_plans(plain, ahead)


def _seed_run(variant):
    b = bind_variant(variant, PlannerConfig(capacity=1024), *analytic_heuristics())
    config = b.config.replace(beta_d=0.5) if variant == "BOTH" else b.config
    kw = dict(steer_fn=b.steer_fn, distance_fn=b.distance_fn, seed=5, max_iterations=1200, progress=False)
    return generate_maps(4, 0.1, 2, 0), config, kw


@functools.lru_cache(maxsize=None)
def _brute_plans(variant):
    """The step-by-step scan's plans, planned once per variant (the scan does not read the ahead bound)."""
    maps, config, kw = _seed_run(variant)
    return plan_instances(maps, config, engine=EngineConfig(nn="brute", steps_per_call=40), **kw)


def test_pass_rows_cover_the_expected_non_goal_targets():
    from ldh_jax.planner.ahead import pass_rows

    assert pass_rows(64, 0.3) == 48  # 44.8 expected, 3.7 the standard deviation
    assert pass_rows(64, 0.0) == 64 and pass_rows(16, 0.3) == 16
    assert pass_rows(64, 1.0) == 8  # at least one block of rows
    assert all(8 <= pass_rows(t, mu) <= t and pass_rows(t, mu) % 8 == 0
               for t in (8, 16, 64, 128) for mu in (0.0, 0.05, 0.3, 0.5, 0.9, 1.0))


@pytest.mark.parametrize("k", [1, 10])
def test_the_goal_list_is_what_the_scan_gives_ties_included(k):
    # Each accepted node enters the tree's goal list as it is inserted; at every count the
    # list must be the scan's k nearest to the goal, by (distance, slot), on a lattice tree
    # where many nodes repeat (equal distances). A dropped write (slot C) changes nothing.
    from types import SimpleNamespace

    from ldh_jax.planner import ahead
    from ldh_jax.planner.tree import init_tree, node_table

    n, capacity = 2, 96
    states, times = lattice_tree(np.random.default_rng(7), capacity, capacity, n, dup=0.5)
    config = PlannerConfig(capacity=capacity, velocity_weight=W)
    goal = states[5] + 0.25  # off the lattice by a quarter: ties come from repeated nodes
    tree = init_tree(states[0], capacity)
    tree = tree.replace(table=node_table(states, times, tree.controls, tree.durations, tree.costs))
    tree = ahead.with_goal_list(tree, SimpleNamespace(goal=goal), config, k)
    add = jax.jit(ahead.add_to_goal_list)
    scan = jax.jit(ahead.goal_scan, static_argnames=("k",))
    for c in range(1, capacity):
        before = (tree.goal_near, tree.goal_dist)
        tree = add(tree, goal, jnp.int32(capacity), config)  # a rejected edge
        np.testing.assert_array_equal(np.asarray(tree.goal_near), np.asarray(before[0]))
        tree = add(tree, goal, jnp.int32(c), config).replace(count=jnp.int32(c + 1))
        want_d, want_s = scan(tree, goal, config, k=k)
        np.testing.assert_array_equal(np.asarray(tree.goal_dist), np.asarray(want_d))
        live = np.isfinite(np.asarray(want_d))
        np.testing.assert_array_equal(np.asarray(tree.goal_near)[live], np.asarray(want_s)[live])
    d = np.asarray(tree.goal_dist)
    assert k == 1 or np.any(d[1:] == d[:-1]), "the lattice should give equal distances among the nearest"


def test_kept_norms_follow_the_inserted_nodes_and_certify_the_scan_nodes():
    # A tree searching ahead keeps its nodes' state norms (ahead.with_norms), each written as
    # its node is inserted; a dropped write (slot C) changes nothing. The pass reads them
    # instead of recomputing them; what it certifies with them must still be the scan's.
    from ldh_jax.planner import ahead, nearest
    from ldh_jax.planner.tree import init_tree, node_table

    n, capacity, count = 3, 640, 600
    rng = np.random.default_rng(11)
    states, times = lattice_tree(rng, capacity, count, n)
    config = PlannerConfig(capacity=capacity, velocity_weight=W)
    tree = init_tree(states[0], capacity)
    tree = tree.replace(table=node_table(states, times, tree.controls, tree.durations, tree.costs))
    tree = ahead.with_norms(tree, config)
    want = np.asarray(nearest.state_norms(points_of(states, times), W))
    np.testing.assert_array_equal(np.asarray(tree.norms), want)
    tree = tree.replace(norms=jnp.zeros_like(tree.norms))
    add = jax.jit(ahead.add_norm)
    for c in range(count):
        tree = add(tree, jnp.int32(capacity), config)  # a rejected edge
        tree = add(tree, jnp.int32(c), config)
    kept = np.asarray(tree.norms)
    np.testing.assert_allclose(kept[:count], want[:count], rtol=1e-6)
    assert not kept[count:].any(), "slots past the inserted nodes must stay unwritten"
    qs = queries(rng, n, 24, states, count)
    x = jnp.stack([q[0] for q in qs])
    t = jnp.asarray([q[1] for q in qs], jnp.float32)
    lt = jnp.asarray([q[2] for q in qs], jnp.float32)
    ahead = jax.jit(lambda *a: nearest.nearest_ahead(*a, W, 1, norms=tree.norms))  # jitted, as in the planner
    d, s, exact = ahead(points_of(states, times), count, x, t, lt)
    assert np.mean(np.asarray(exact)) >= 0.5, "the bound should certify most targets"
    for j, (xq, tq, lq) in enumerate(qs):
        _, want_s, want_d = brute(states, times, count, xq, tq, lq, 1)
        if exact[j]:
            np.testing.assert_array_equal(np.asarray(d[j]), np.asarray(want_d))
            np.testing.assert_array_equal(np.asarray(s[j]), np.asarray(want_s))
