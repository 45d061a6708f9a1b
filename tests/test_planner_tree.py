"""Tree pytree, size classes, memory estimate, refusal and batch splitting (small plans, no big compiles)."""

import jax.numpy as jnp
import numpy as np
import pytest

from ldh_jax.planner import EngineConfig, PlannerConfig, PlannerMemoryError, Tree, estimate_memory, init_tree, path_to
from ldh_jax.planner import plan_instances, tier_sizes
from ldh_jax.planner.engine import bucket_sizes, padded_obstacles
from ldh_jax.planner.tree import prefix_for, tree_nbytes
from planner_cases import easy_instance, make_instance


def test_init_tree_shapes_and_sentinels():
    start = jnp.asarray([[1.0, 2.0, 0.0, 0.0], [3.0, 1.0, 0.1, 0.0]])
    t = init_tree(start, 8)
    assert t.states.shape == (8, 2, 4) and t.controls.shape == (8, 2, 2)
    assert t.capacity == 8 and t.num_robots == 2
    np.testing.assert_array_equal(t.states[Tree.ROOT_INDEX], start)
    assert np.all(np.asarray(t.parents) == Tree.NO_PARENT)
    assert int(t.count) == 1 and int(t.iterations) == 0 and not bool(t.solved)
    assert int(t.goal_node) == Tree.NO_NODE and int(t.steps) == 0


def test_tree_nbytes_hand_count():
    # C=10, N=2: states 10*2*4*4 + controls 10*2*2*4 + 4 per-node float/int32 arrays 4*10*4
    # + the node table (6N + 3) * 10 * 4 + count, iterations, goal_node, solved_at, first_rollout, steps (int32)
    # + solved (bool).
    assert tree_nbytes(2, 10) == 320 + 160 + 160 + 600 + 24 + 1


def test_tiers():
    assert tier_sizes(4096, 1024) == (1024, 2048, 4096)
    assert tier_sizes(5000, 1024) == (1024, 2048, 4096, 5000)
    assert tier_sizes(512, 1024) == (512,)
    assert prefix_for(1, 5000, 1024) == 1024
    assert prefix_for(1025, 5000, 1024) == 2048
    assert prefix_for(4097, 5000, 1024) == 5000
    assert prefix_for(9999, 5000, 1024) == 5000


def test_buckets_and_obstacle_padding():
    assert bucket_sizes(100, 4) == [100, 25, 7, 2, 1]
    assert bucket_sizes(1, 4) == [1]
    assert padded_obstacles([easy_instance()], EngineConfig()) == 8
    assert padded_obstacles([make_instance([[1, 1, 0, 0]], [[3, 3, 0, 0]])], EngineConfig()) == 8


def test_path_to_follows_parents():
    parents = np.array([Tree.NO_PARENT, 0, 1, 0, 2])
    z = np.zeros(5)
    t = Tree(states=z, times=z, parents=parents, controls=z, durations=z, costs=z, count=5, iterations=0,
             solved=True, goal_node=4, solved_at=1, first_rollout=Tree.FIRST_NONE, steps=0)
    np.testing.assert_array_equal(path_to(t, 4), [0, 1, 2, 4])
    np.testing.assert_array_equal(path_to(t, 0), [0])
    with pytest.raises(ValueError):
        path_to(t.replace(parents=np.array([1, 0, 1, 0, 2])), 4)


def test_paper_scale_fits_24gb():
    # B=100 maps x 16 robots x 50k nodes, the memory target.
    need = estimate_memory(100, 16, 16, PlannerConfig(capacity=50_000))
    assert need < 24e9
    assert need > 100 * tree_nbytes(16, 50_000)


def test_refuses_before_allocating():
    with pytest.raises(PlannerMemoryError, match="exceeds the 0.001 GB limit"):
        plan_instances([easy_instance()], PlannerConfig(capacity=10**6, beta_s=0.0, beta_d=0.0),
                       engine=EngineConfig(memory_limit_gb=0.001), progress=False)


def test_config_checks():
    with pytest.raises(ValueError):
        PlannerConfig(beta_s=1.5).check()
    with pytest.raises(ValueError):
        PlannerConfig(capacity=4).check()
    with pytest.raises(ValueError, match="needs a steer_fn"):
        plan_instances([easy_instance()], PlannerConfig(capacity=64), progress=False)


def test_encoding_cache_is_in_the_memory_estimate():
    cfg = PlannerConfig(capacity=30_000)
    plain = estimate_memory(5, 8, 16, cfg)
    cached = estimate_memory(5, 8, 16, cfg, cache_width=64)
    assert cached - plain >= 5 * 30_000 * 8 * 64 * 4


def test_a_capacity_below_the_ahead_threshold_scans_and_holds_nothing_for_the_pass():
    # No tree of capacity 1,024 reaches the 2k size class where the search ahead starts: it
    # scans from the start, without goal lists, norms or pass arrays (nothing to compile for them).
    from ldh_jax.planner.search import Scan, SearchAhead, search_for

    ahead = EngineConfig(nn="ahead")
    assert isinstance(search_for(ahead, PlannerConfig(capacity=ahead.ahead_min_prefix - 1)), Scan)
    assert isinstance(search_for(ahead, PlannerConfig(capacity=ahead.ahead_min_prefix)), SearchAhead)
    assert isinstance(search_for(EngineConfig(nn="ahead", ahead_min_prefix=0), PlannerConfig(capacity=256)), SearchAhead)
    small = PlannerConfig(capacity=1024)
    assert estimate_memory(5, 8, 16, small, ahead) == estimate_memory(5, 8, 16, small, EngineConfig(nn="brute"))


def test_searching_ahead_is_in_the_memory_estimate():
    # nn="ahead" holds [T, capacity] bounds per map: 5 maps x 30k slots x 32 steps x 4 B, at least twice.
    cfg = PlannerConfig(capacity=30_000)
    brute = estimate_memory(5, 8, 16, cfg, EngineConfig(nn="brute"))
    ahead = estimate_memory(5, 8, 16, cfg, EngineConfig(nn="ahead", ahead_steps=32))
    assert ahead - brute >= 2 * 5 * 30_000 * 32 * 4


def test_the_default_memory_limit_is_half_the_machines_and_a_given_one_is_kept():
    import os

    from ldh_jax.planner.config import MEMORY_SHARE

    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 1e9
    assert EngineConfig().memory_gb() == pytest.approx(MEMORY_SHARE * total) and MEMORY_SHARE == 0.5
    assert EngineConfig(memory_limit_gb=3.0).memory_gb() == 3.0


def test_a_batch_past_the_memory_limit_is_split_and_plans_the_same():
    from ldh_jax.generate import generate_maps

    maps = generate_maps(2, 0.1, 5, 0)
    cfg = PlannerConfig(capacity=256, beta_s=0.0, beta_d=0.0)
    two = estimate_memory(2, 2, padded_obstacles(maps, EngineConfig()), cfg) / 1e9  # room for 2 maps, not 3
    notes = []
    kw = dict(seed=0, max_iterations=40, progress=False, keep_trees=False)
    split = plan_instances(maps, cfg, engine=EngineConfig(memory_limit_gb=1.01 * two), log=notes.append, **kw)
    assert any("batches of 2 maps of N=2 robots, not 5" in n for n in notes), notes
    whole = plan_instances(maps, cfg, **kw)
    assert [(r.name, r.iterations, r.nodes, repr(r.cost)) for r in split] == [
        (r.name, r.iterations, r.nodes, repr(r.cost)) for r in whole]
