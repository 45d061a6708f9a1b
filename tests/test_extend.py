"""Policy extensions and edge truncation (ldh_jax.planner.extend), beside the paper's step.

The unit tests run the pieces unbatched on hand-made scenes; the planner tests plan
4-robot generated maps with the shipped heads. A call of 64 steps may add 64 L nodes, so
the engine's size class starts past the search-ahead threshold (2048): the search ahead
runs from the first call, with its window of new nodes, as users' runs do.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.tree_util import Partial

from ldh_jax.exact.dynamics import edge_check
from ldh_jax.generate import EVAL_SEED, generate_maps
from ldh_jax.learned.checkpoints import load_default_heads
from ldh_jax.planner import EngineConfig, PlannerConfig, PlanOptions, bind_variant, init_tree, plan_instances
from ldh_jax.planner.ahead import with_goal_list, with_norms
from ldh_jax.planner.extend import Segment, insert_segment, policy_extension, truncate_edge
from ldh_jax.instances.problem import to_problem
from ldh_jax.learned.policy import RolloutConfig, rollout
from ldh_jax.learned.safety import SafetyConfig, with_safety
from ldh_jax.exact.validator import validate
from paper_golden import tree_digest
from planner_cases import make_instance

CONFIG = PlannerConfig(capacity=4096)


@pytest.fixture(scope="module")
def heads():
    return load_default_heads()


@pytest.fixture(scope="module")
def maps():
    return generate_maps(4, 0.2, 3, EVAL_SEED)


def _check(problem, margin=0.0):
    return lambda x, u, dt, t: edge_check(x, u, dt, problem, margin=margin)


def test_goal_extension_from_the_root_is_the_closed_loop_rollout(heads, maps):
    """Toward the goal, before any robot arrives, the extension's steps are the closed loop's."""
    steer = heads[0]
    problem = to_problem(maps[0])
    steps = 20  # 2 s: no robot of this map is home yet (checked below)
    cfg = CONFIG.replace(extend_steps=steps)
    safe = with_safety(steer)
    seg = jax.jit(lambda p: policy_extension(safe, p.start, 0.0, p.goal, jnp.asarray(True), jnp.asarray(True), p,
                                             cfg, _check(p)))(problem)
    ref = jax.jit(lambda p: rollout(steer, p, RolloutConfig(max_steps=steps, safety=SafetyConfig())))(problem)
    assert int(seg.length) == steps == int(ref.num_steps)
    # Two compiled programs of the same ops: equal up to float32 rounding.
    np.testing.assert_allclose(np.asarray(seg.states), np.asarray(ref.states[1:]), atol=1e-5)
    np.testing.assert_allclose(np.asarray(seg.controls), np.asarray(ref.controls), atol=1e-5)
    np.testing.assert_allclose(np.asarray(seg.durations), 0.1)
    d = np.sum((np.asarray(seg.states) - np.asarray(problem.goal)) ** 2, -1)
    assert np.all(d > float(problem.goal_threshold) / problem.num_robots)  # nobody parked


def test_extension_stops_at_the_first_rejected_step_and_parks_arrived_robots():
    # Robot 0 drives into a box; robot 1 starts inside its goal region and must brake to rest.
    inst = make_instance([[1, 1, 0.3, 0], [3, 3, 0.2, 0]], [[3.5, 1, 0, 0], [3, 3, 0, 0]],
                         boxes=[(1.5, 0.5, 2.0, 1.5)])
    problem = to_problem(inst)
    push = Partial(lambda obs: jnp.broadcast_to(jnp.asarray([0.5, 0.0]), obs.goal.shape[:-1] + (2,)))
    cfg = CONFIG.replace(extend_steps=40, park=True)
    seg = policy_extension(push, problem.start, 0.0, problem.goal, jnp.asarray(True), jnp.asarray(True), problem,
                           cfg, _check(problem))
    m = int(seg.length)
    assert 0 < m < 40
    x = problem.start
    for i in range(m):  # every kept step is valid and chains from the last
        x1, ok = edge_check(x, seg.controls[i], seg.durations[i], problem)
        assert bool(ok)
        np.testing.assert_allclose(np.asarray(x1), np.asarray(seg.states[i]), atol=1e-6)
        x = x1
    _, ok = edge_check(x, seg.controls[m], seg.durations[m], problem)
    assert not bool(ok)  # the step after the prefix is the rejected one
    np.testing.assert_allclose(np.asarray(seg.states[m - 1, 1, 2:]), 0.0, atol=1e-6)  # robot 1 at rest
    off = policy_extension(push, problem.start, 0.0, problem.goal, jnp.asarray(True), jnp.asarray(False), problem,
                           cfg, _check(problem))
    assert int(off.length) == 0


def test_truncation_keeps_the_longest_valid_grid_prefix():
    inst = make_instance([[1, 1, 0.5, 0], [3, 3, 0, 0]], [[3.5, 1, 0, 0], [3, 2, 0, 0]], boxes=[(1.5, 0.5, 2.0, 1.5)])
    problem = to_problem(inst)
    u, dt = jnp.zeros((2, 2)), jnp.asarray(0.8)
    _, ok = edge_check(problem.start, u, dt, problem)
    assert not bool(ok)  # robot 0 reaches the box (0.375 m away at 0.5 m/s) after 0.75 s
    x1, tau, ok = truncate_edge(problem.start, u, dt, 0.0, _check(problem), CONFIG)
    assert bool(ok)
    np.testing.assert_allclose(float(tau), 0.7, rtol=1e-6)  # 7/8 of 0.8 s is clear, the full edge is not
    np.testing.assert_allclose(np.asarray(x1[0, :2]), [1.35, 1.0], rtol=1e-6)
    # Too close for any prefix of at least dt_min: rejected.
    near = make_instance([[1.37, 1, 0.5, 0], [3, 3, 0, 0]], [[3.5, 1, 0, 0], [3, 2, 0, 0]],
                         boxes=[(1.5, 0.5, 2.0, 1.5)])
    _, _, ok = truncate_edge(to_problem(near).start, u, dt, 0.0, _check(to_problem(near)), CONFIG)
    assert not bool(ok)


def test_inserted_segment_keeps_goal_list_and_norms_as_a_scan_gives_them(maps):
    problem = to_problem(maps[0])
    tree = init_tree(problem.start, 64)
    tree = with_norms(with_goal_list(tree, problem, CONFIG, 4), CONFIG)
    key = jax.random.key(3)
    for length in (5, 0, 7, 7):
        key, k = jax.random.split(key)
        states = problem.start + 0.3 * jax.random.normal(k, (7,) + problem.start.shape)
        seg = Segment(states, jnp.zeros((7, 4, 2)), jnp.full((7,), 0.1), jnp.asarray(length, jnp.int32), jnp.asarray(False))
        count = int(tree.count)
        tree, written, valid, slots = insert_segment(tree, seg, count - 1, 0.0, 0.0, None, problem.goal, CONFIG)
        assert int(tree.count) == count + length
        np.testing.assert_array_equal(np.asarray(slots[:length]), np.arange(count, count + length))
        np.testing.assert_array_equal(np.asarray(tree.parents[count:count + length]),
                                      np.r_[count - 1, np.arange(count, count + length - 1)][:length])
    fresh = with_norms(with_goal_list(tree, problem, CONFIG, 4), CONFIG)
    np.testing.assert_array_equal(np.asarray(tree.goal_near), np.asarray(fresh.goal_near))
    np.testing.assert_array_equal(np.asarray(tree.goal_dist), np.asarray(fresh.goal_dist))
    np.testing.assert_array_equal(np.asarray(tree.norms), np.asarray(fresh.norms))


def test_insert_segment_stops_at_the_capacity():
    problem = to_problem(make_instance([[1, 1, 0, 0]], [[3, 1, 0, 0]]))
    tree = init_tree(problem.start, 8)
    seg = Segment(jnp.ones((10, 1, 4)), jnp.zeros((10, 1, 2)), jnp.full((10,), 0.1), jnp.asarray(10, jnp.int32), jnp.asarray(False))
    tree, _, valid, _ = insert_segment(tree, seg, 0, 0.0, 0.0)
    assert int(tree.count) == 8 and int(valid.sum()) == 7


def _plan(maps, variant, heads, safety=True, guidance=False, perturb=True, **kw):
    """BOTH+ as ``plan --variant BOTH+ --guidance off`` binds it (the layer and perturbations on), by default."""
    steer, dist = heads
    b = bind_variant(variant, CONFIG.replace(**kw.pop("config", {})), steer, dist, safety=safety, guidance=guidance,
                     perturb=perturb)
    return plan_instances(maps, b.config, PlanOptions(seed=0, progress=False, **kw), steer_fn=b.steer_fn,
                          distance_fn=b.distance_fn)


@pytest.fixture(scope="module")
def both_plus(maps, heads):
    return _plan(maps, "BOTH+", heads, max_iterations=300, batch=3, config=dict(capacity=8192))


def test_both_plus_plans_validate_and_pass_the_prefix_thresholds(both_plus, maps):
    assert sum(r.success for r in both_plus) >= 2
    for inst, r in zip(maps, both_plus):
        if r.success:
            report = validate(inst, r.solution)
            assert report.valid, report.errors
    assert max(r.nodes for r in both_plus) > 4096 - 64 * 30  # trees that grew under the pass, with its window of new nodes


def test_both_plus_results_do_not_depend_on_batch_or_nearest_search(both_plus, maps, heads):
    one = _plan(maps, "BOTH+", heads, max_iterations=300, batch=1, engine=EngineConfig(nn="brute"),
                config=dict(capacity=8192))
    for a, b in zip(both_plus, one):
        assert (a.success, a.iterations, a.nodes) == (b.success, b.iterations, b.nodes)
        assert tree_digest(a.tree) == tree_digest(b.tree)


def test_truncation_keeps_the_valid_prefixes_of_rejected_edges(maps):
    """Plain RRT on a 20% map, with and without truncation, the same seed and iteration budget: the
    truncated tree holds edges that were cut (so it holds more nodes), each still a valid edge."""
    def plan(truncate):
        b = bind_variant("NONE", CONFIG.replace(truncate=truncate))
        return plan_instances(maps[:1], b.config, PlanOptions(seed=0, progress=False, max_iterations=400))[0]

    whole, cut = plan(False), plan(True)
    assert cut.nodes > whole.nodes, (whole.nodes, cut.nodes)  # rejected edges kept as prefixes
    # An edge is the drawn Δt of its iteration, or, truncated, a grid fraction j/8 of it: the truncated tree
    # holds such fractions, the whole one none.
    from ldh_jax.core.seeding import map_key
    from ldh_jax.planner.extend import TRUNCATE_GRID
    from ldh_jax.planner.rrt import planning_problem
    from ldh_jax.planner.sampling import iteration_draws

    problem = to_problem(maps[0])
    config = bind_variant("NONE", CONFIG).config
    key = map_key(0, maps[0].name)
    drawn = np.asarray(jax.vmap(lambda i: iteration_draws(key, i, planning_problem(problem), config,
                                                          (False, False))[3]["dt"])(jnp.arange(400)))
    fractions = (drawn[:, None] * np.arange(1, TRUNCATE_GRID)[None] / TRUNCATE_GRID).ravel()

    def cut_edges(tree):
        d = np.asarray(tree.durations)[1:]
        exact = np.isclose(d[:, None], drawn[None], rtol=0, atol=1e-7).any(axis=1)
        part = np.isclose(d[:, None], fractions[None], rtol=0, atol=1e-7).any(axis=1)
        return int(np.sum(part & ~exact)), int(np.sum(exact))

    assert cut_edges(whole.tree)[0] == 0 and cut_edges(whole.tree)[1] == whole.nodes - 1
    assert cut_edges(cut.tree)[0] >= 1, cut_edges(cut.tree)
    tree = cut.tree
    d = np.asarray(tree.durations)[1:]
    assert np.all((d >= 0.1 - 1e-6) & (d <= 0.75 + 1e-6))  # never shorter than dt_min
    # Every edge of the truncated tree, parent to node, is valid under the exact check.
    parents = np.asarray(tree.parents)[1:]
    x0, u = np.asarray(tree.states)[parents], np.asarray(tree.controls)[1:]
    x1, ok = jax.vmap(lambda a, b, c: edge_check(a, b, c, problem))(jnp.asarray(x0), jnp.asarray(u), jnp.asarray(d))
    assert bool(np.all(ok))
    np.testing.assert_allclose(np.asarray(x1), np.asarray(tree.states)[1:], atol=1e-5)


def test_plan_cli_runs_both_plus_behind_the_layer_by_default(both_plus, maps, tmp_path):
    import json

    from ldh_jax import plan
    from ldh_jax.instances.problem import save_instance
    from ldh_jax.instances.results import read_results

    files = []
    for inst in maps:
        files.append(str(tmp_path / f"{inst.name}.yaml"))
        save_instance(inst, files[-1])
    out = tmp_path / "out"
    # The step-by-step scan, as in the batch-of-one run above: the same compiled kernels (the plans do not depend on it).
    assert plan.main([*files, "--variant", "BOTH+", "--max-iterations", "300", "--capacity", "8192", "--batch", "1",
                      "--nn", "brute", "--guidance", "off", "--time-limit", "0", "--out", str(out), "--no-progress"]) == 0
    settings = json.loads((out / "settings.json").read_text())
    assert (settings["safety"], settings["variant"], settings["extend_steps"]) == ("on", "BOTH+", 0)
    rows = {r["map"]: r for r in read_results(str(out / "results.csv"))}
    for r in both_plus:  # the same plans as the library call in a batch of 3
        assert (int(rows[r.name]["iterations"]), int(rows[r.name]["nodes"])) == (r.iterations, r.nodes)
        assert (str(rows[r.name]["success"]) in ("True", "1")) == r.success


def test_the_first_iteration_is_the_closed_loop_rollout_from_the_root(both_plus, maps, heads):
    tree = both_plus[0].tree
    steps = 20
    np.testing.assert_array_equal(np.asarray(tree.parents[1:steps + 1]), np.arange(steps))  # a chain from the root
    ref = jax.jit(lambda p: rollout(heads[0], p, RolloutConfig(max_steps=steps, safety=SafetyConfig())))(
        to_problem(maps[0]))
    # The planner clips to bounds shrunk by 2e-5 (rrt.planning_problem): the same rollout up to that.
    np.testing.assert_allclose(np.asarray(tree.states[1:steps + 1]), np.asarray(ref.states[1:]), atol=1e-4)
