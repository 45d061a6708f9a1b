"""The per-map expansion kernel: hand-checked distances, sampling, steering and inserts.

Tests run :func:`run_chunk` on few shapes (B=1, C=64, 10 steps per call) so
they share compiled code; the recompile guard checks that float hyperparameters,
budgets, seeds and fresh heuristic wrappers do not retrace.
"""

import jax
import jax.numpy as jnp
import numpy as np
from jax.tree_util import Partial

from ldh_jax.exact.dynamics import propagate
from ldh_jax.instances.problem import stack_problems
from ldh_jax.planner import PlannerConfig, init_tree, map_key, planning_problem, run_chunk
from ldh_jax.planner.rrt import approx_steer, state_distance
from ldh_jax.planner.sampling import sample_target, uniform_disc
from planner_cases import make_instance

C = 64
NONE = PlannerConfig(capacity=C, beta_s=0.0, beta_d=0.0)
FREE = make_instance([[1, 1, 0, 0], [3, 3, 0, 0]], [[3, 1, 0, 0], [1, 3, 0, 0]], boxes=[(1.8, 1.8, 2.2, 2.2)])


STEPS = 10  # static steps per call; tests repeat calls rather than vary it
NO_CAP = 2**31 - 1  # no step cap on the policy extensions (run_chunk's budgets: iterations, step cap)


def grow(inst, steps, config=NONE, steer_fn=None, distance_fn=None, budget=10**6, seed=0, capacity=C):
    problems = planning_problem(stack_problems([inst], 8))
    trees = jax.vmap(init_tree, in_axes=(0, None))(problems.start, capacity)
    keys = map_key(seed, inst.name)[None]
    assert steps % STEPS == 0
    for _ in range(steps // STEPS):
        trees = run_chunk(trees, problems, keys, jnp.asarray([[budget, NO_CAP]], jnp.int32),
                          config.replace(capacity=capacity),
                          steer_fn, distance_fn, num_steps=STEPS)
    return jax.tree.map(lambda a: np.asarray(a[0]), trees), problems


def const_steer(obs):
    return jnp.broadcast_to(jnp.asarray([0.2, -0.1]), obs.goal.shape[:-1] + (2,))


def test_state_distance_hand_computed():
    target = jnp.zeros((2, 4))
    x = jnp.asarray([[[3.0, 0, 0, 0], [0, 4.0, 0, 0]],  # positions only: 5
                     [[0, 0, 1.0, 0], [0, 0, 0, 0]]])  # velocity only: 0.3
    np.testing.assert_allclose(state_distance(x, target, 0.3), [5.0, 0.3], rtol=1e-6)


def test_sample_target_bounds_and_goal_bias():
    problem = planning_problem(stack_problems([FREE]))
    problem = jax.tree.map(lambda a: a[0], problem)
    keys = jax.random.split(jax.random.key(0), 512)
    sample = jax.vmap(sample_target, in_axes=(0, None, None))
    x, t, g = sample(keys, problem, NONE.replace(goal_bias=0.0))
    assert not g.any()
    assert np.all((x[..., :2] >= 0) & (x[..., :2] <= 4))
    assert np.all(np.linalg.norm(x[..., 2:], axis=-1) <= 0.5)
    assert np.all((t >= 0) & (t <= 60))
    x, _, g = sample(keys, problem, NONE.replace(goal_bias=1.0))
    assert g.all() and np.allclose(x, problem.goal)
    _, _, g = sample(keys, problem, NONE)
    assert 0.2 < g.mean() < 0.4  # mu = 0.3


def test_approx_steer_keeps_the_closest_admissible_candidate():
    problem = jax.tree.map(lambda a: a[0], planning_problem(stack_problems([FREE])))
    x_near = jnp.asarray([[1.0, 1, 0.4, 0], [3, 3, 0, 0]])
    x_rand = jnp.asarray([[2.0, 1, 0.5, 0], [3, 2, 0, -0.5]])
    key = jax.random.key(3)
    u = approx_steer(key, x_near, x_rand, 0.5, problem, NONE)
    cands = uniform_disc(key, problem.max_acceleration, (NONE.num_controls,))
    assert np.all(np.linalg.norm(cands, axis=-1) <= problem.max_acceleration)
    x1 = jax.vmap(propagate, in_axes=(None, 0, None))(x_near, cands, 0.5)
    d = np.asarray(state_distance(x1, x_rand, 0.3))
    ok = np.all(np.linalg.norm(x1[..., 2:], axis=-1) <= problem.max_velocity, axis=-1)
    assert ok.any()
    best = np.flatnonzero(ok)[np.argmin(d[ok])]
    np.testing.assert_array_equal(u, cands[best])


def test_rejected_edges_write_nothing():
    # The disc starts 5e-5 m from the wall, inside the 1e-4 m edge margin: every edge fails.
    r = 0.125
    stuck = make_instance([[r + 5e-5, 2, 0, 0]], [[3, 2, 0, 0]], name="stuck")
    tree, problems = grow(stuck, 10)
    empty = jax.tree.map(np.asarray, init_tree(problems.start[0], C))
    assert int(tree.count) == 1 and int(tree.iterations) == 10 and not tree.solved
    for got, want in zip(jax.tree.leaves(tree.replace(iterations=0)), jax.tree.leaves(empty)):
        np.testing.assert_array_equal(got, want)


def test_accepted_edges_follow_the_dynamics():
    tree, problems = grow(FREE, 40)
    n = int(tree.count)
    assert 1 < n <= 41 and int(tree.iterations) == 40
    k = np.arange(1, n)
    par = tree.parents[k]
    assert np.all(par < k) and np.all(par >= 0)
    np.testing.assert_allclose(tree.states[k], jax.vmap(propagate)(tree.states[par], tree.controls[k], tree.durations[k]),
                               atol=1e-6)
    np.testing.assert_allclose(tree.times[k], tree.times[par] + tree.durations[k], rtol=1e-6)
    edge = np.sum(tree.controls[k] ** 2, axis=(-2, -1)) * tree.durations[k]
    np.testing.assert_allclose(tree.costs[k], tree.costs[par] + edge, rtol=1e-5)
    assert np.all((tree.durations[k] >= 0.1) & (tree.durations[k] <= 0.75))
    assert np.all(np.linalg.norm(tree.controls[k], axis=-1) <= 0.5)
    assert np.all(tree.parents[n:] == -1) and np.all(tree.states[n:] == 0)  # untouched slots


def test_budget_is_exact_and_solved_maps_stop():
    tree, _ = grow(FREE, 30, budget=7)
    assert int(tree.iterations) == 7
    # Goal == start: the first accepted edge from rest stays within the goal set
    # (|u dt|^2 <= (0.5 * 0.75)^2 per robot < 0.2).
    home = make_instance([[1, 1, 0, 0]], [[1, 1, 0, 0]], name="home")
    tree, _ = grow(home, 30)
    assert tree.solved and int(tree.goal_node) == 1 and int(tree.count) == 2
    assert int(tree.iterations) <= 2


def test_capacity_does_not_change_the_result():
    small, _ = grow(FREE, 40)
    big, _ = grow(FREE, 40, capacity=2 * C)
    for a, b in zip(jax.tree.leaves(small.replace(table=None)), jax.tree.leaves(big.replace(table=None))):
        np.testing.assert_array_equal(a, b[:C] if np.ndim(b) else b)
    np.testing.assert_array_equal(small.table, big.table[:, :C])  # the node axis is last there


def test_steer_heuristic_is_used_with_probability_beta_s():
    steer = Partial(const_steer)
    always, _ = grow(FREE, 30, NONE.replace(beta_s=1.0), steer_fn=steer)
    k = np.arange(1, int(always.count))
    # |(0.2, -0.1)| < a_max = 0.5, so clipping leaves it as it is.
    np.testing.assert_allclose(always.controls[k], np.broadcast_to([0.2, -0.1], always.controls[k].shape), rtol=1e-6)
    never, _ = grow(FREE, 30, NONE.replace(beta_s=0.0), steer_fn=steer)
    plain, _ = grow(FREE, 30)
    np.testing.assert_array_equal(never.controls, plain.controls)  # same streams, steer unused


def test_distance_heuristic_sees_k_candidates():
    seen = []

    def farthest(obs):
        seen.append(obs.goal.shape)
        return -jnp.linalg.norm(obs.goal[..., :2], axis=-1)

    guided, _ = grow(FREE, 40, NONE.replace(beta_d=1.0), distance_fn=Partial(farthest))
    assert seen and seen[0] == (NONE.k_nearest, 2, 4)  # [K, N] observations per map
    plain, _ = grow(FREE, 40)
    assert not np.array_equal(guided.parents, plain.parents)
    k = np.arange(1, int(guided.count))
    assert np.all(guided.parents[k] < k)


def small_heads():
    """Random (untrained) learned heads: split heads, so the planner may cache them."""
    from ldh_jax.learned.checkpoints import HeadFn
    from ldh_jax.learned.models import config_for, init_params
    from ldh_jax.learned.observation import ObservationConfig

    obs = ObservationConfig()
    s, d = config_for("steer", obs), config_for("distance", obs)
    return HeadFn(s, init_params(s, 1)), HeadFn(d, init_params(d, 2))


def grow_cached(inst, steps, config, steer_fn, distance_fn, cache=True, seed=0):
    """Like :func:`grow`, with the trees given encoding caches for the heads marked in ``cache``."""
    from ldh_jax.planner.rrt import with_caches
    from ldh_jax.planner.tree import without_caches

    problems = planning_problem(stack_problems([inst], 8))
    trees = jax.vmap(init_tree, in_axes=(0, None))(problems.start, C)
    if cache:
        trees = jax.vmap(with_caches, in_axes=(0, 0, None, None, None))(trees, problems, config, steer_fn, distance_fn)
    keys = map_key(seed, inst.name)[None]
    for _ in range(steps // STEPS):
        trees = run_chunk(trees, problems, keys, jnp.asarray([[10**6, NO_CAP]], jnp.int32), config, steer_fn, distance_fn,
                          num_steps=STEPS)
    return trees, jax.tree.map(lambda a: np.asarray(a[0]), without_caches(trees)), problems


def test_cached_encodings_give_the_same_tree():
    # BOTH with learned heads: the per-node encoding caches must not change what is planned.
    steer, distance = small_heads()
    both = NONE.replace(beta_s=0.5, beta_d=1.0)
    trees, cached, problems = grow_cached(FREE, 40, both, steer, distance)
    _, plain, _ = grow_cached(FREE, 40, both, steer, distance, cache=False)
    assert int(cached.count) > 5
    for a, b in zip(jax.tree.leaves(cached), jax.tree.leaves(plain)):
        np.testing.assert_array_equal(a, b)
    # Every live node's cache row is its encoding; empty slots are untouched.
    from ldh_jax.planner.rrt import node_encodings

    n = int(cached.count)
    p0 = jax.tree.map(lambda a: a[0], problems)
    want = jax.vmap(lambda x: node_encodings(distance, x, p0, both))(jnp.asarray(cached.states[:n]))
    np.testing.assert_allclose(trees.distance_cache[0, :n], want, rtol=1e-6, atol=1e-7)
    assert not np.any(np.asarray(trees.steer_cache[0, n:]))


def test_the_node_table_holds_every_live_node():
    # The step reads nodes only from the coordinate-major table; the row-major buffers are
    # written from the column read back, so both must hold the same fields, column by column.
    steer, distance = small_heads()
    both = NONE.replace(beta_s=0.5, beta_d=0.5)
    trees, with_table, _ = grow_cached(FREE, 48, both, steer, distance)
    assert int(with_table.count) > 5
    # The table holds every live node's fields, column by column.
    from ldh_jax.planner.tree import node_table

    got = np.asarray(trees.table[0])
    want = np.asarray(node_table(*(jnp.asarray(getattr(with_table, f)) for f in
                                   ("states", "times", "controls", "durations", "costs"))))
    np.testing.assert_array_equal(got, want)


def test_safety_wrapped_steer_takes_the_full_observation():
    from ldh_jax.planner.rrt import cacheable
    from ldh_jax.learned.safety import with_safety

    steer, distance = small_heads()
    assert cacheable(steer) and cacheable(distance) and not cacheable(with_safety(steer))
    assert not cacheable(Partial(const_steer))


def test_no_retrace_for_betas_budgets_seeds_or_fresh_wrappers():
    grow(FREE, 10, NONE.replace(beta_s=0.5), steer_fn=Partial(const_steer))
    before = run_chunk._cache_size()
    grow(FREE, 20, NONE.replace(beta_s=0.25, goal_bias=0.1, lambda_t=0.0), steer_fn=Partial(const_steer))
    grow(FREE, 30, NONE.replace(beta_s=1.0, dt_max=0.5), steer_fn=Partial(const_steer), budget=4, seed=3)
    assert run_chunk._cache_size() == before
