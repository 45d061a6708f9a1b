"""The batched driver end to end: NONE solves small maps, batch independence, variants.

Seeds below are pinned where plain RRT solves quickly on the reference machine; each
test tries a few in order, so a different float rounding elsewhere costs time, not a
failure.
"""

import time

import numpy as np
import pytest

from ldh_jax.generate import generate_maps
from ldh_jax.planner import EngineConfig, PlannerConfig, analytic_heuristics, bind_variant, estimate_memory, plan_instances
from ldh_jax.instances.problem import load_instance
from ldh_jax.exact.validator import validate
from planner_cases import SWAP2, easy_instance

SOLVE = PlannerConfig(capacity=8192)


def solve_with_some_seed(inst, seeds, max_iterations=6000):
    cfg = bind_variant("NONE", SOLVE).config
    for seed in seeds:
        (res,) = plan_instances([inst], cfg, seed=seed, max_iterations=max_iterations, progress=False)
        if res.success:
            return res
    return res


@pytest.mark.parametrize("which", ["swap2", "generated"])
def test_none_solves_small_maps_and_solutions_validate(which):
    if which == "swap2":
        inst, seeds = load_instance(SWAP2), (15, 21, 23, 9)
    else:
        inst, seeds = generate_maps(2, 0.1, 12, 0)[11], (4, 3, 7, 1)
    res = solve_with_some_seed(inst, seeds)
    assert res.success, f"NONE did not solve {inst.name}"
    report = validate(inst, res.solution)
    assert report.valid, report.errors
    assert res.cost == pytest.approx(res.solution.computed_cost)
    assert res.makespan == pytest.approx(float(np.sum(res.solution.robots[0].durations)))
    assert res.nodes == len(res.tree.parents) and res.iterations >= res.nodes - 1
    assert res.tree.solved and res.reason == ""


SMALL = PlannerConfig(capacity=256)


def _same(a, b):
    assert (a.name, a.success, a.reason, a.iterations, a.nodes) == (b.name, b.success, b.reason, b.iterations, b.nodes)
    assert a.cost == b.cost or (np.isnan(a.cost) and np.isnan(b.cost))
    for name in ("states", "times", "parents", "controls", "durations", "costs"):
        np.testing.assert_array_equal(getattr(a.tree, name), getattr(b.tree, name))


def test_a_map_gives_identical_results_alone_and_in_a_batch_of_64():
    # 50 easy maps finish within the first chunk; the 14 others are re-packed 64 -> 16.
    maps = generate_maps(2, 0.1, 14, 0) + [easy_instance(f"easy_{k:02d}") for k in range(50)]
    cfg = bind_variant("NONE", SMALL).config
    notes = []
    batch = plan_instances(maps, cfg, seed=5, max_iterations=150, progress=False, log=notes.append)
    assert [r.name for r in batch] == [m.name for m in maps]
    assert all(r.success for r in batch[14:])
    assert any("re-packing 14 unfinished maps from a batch of 64 into 16" in n for n in notes), notes
    assert all(r.iterations == 150 for r in batch[:14] if not r.success)
    for k in (0, 9, 20):
        (alone,) = plan_instances([maps[k]], cfg, seed=5, max_iterations=150, progress=False)
        _same(alone, batch[k])


@pytest.mark.parametrize("variant", ["STEER", "DISTANCE", "BOTH"])
def test_heuristic_variants_run_through_the_same_loop(variant):
    steer, dist = analytic_heuristics()
    maps = [easy_instance(), generate_maps(2, 0.1, 1, 0)[0]]
    binding = bind_variant(variant, SMALL, steer, dist)
    assert (binding.steer_fn is None) == (variant == "DISTANCE")
    assert (binding.distance_fn is None) == (variant == "STEER")
    res = plan_instances(maps, binding.config, steer_fn=binding.steer_fn, distance_fn=binding.distance_fn,
                         seed=1, max_iterations=100, progress=False)
    (plain,) = plan_instances(maps[1:], bind_variant("NONE", SMALL).config, seed=1, max_iterations=100,
                              progress=False)
    assert res[0].success and validate(maps[0], res[0].solution).valid
    hard = res[1]
    assert hard.iterations == 100 or hard.success
    k = np.arange(1, hard.nodes)
    assert np.all(hard.tree.parents[k] < k)
    assert not np.array_equal(hard.tree.parents, plain.tree.parents) or \
        not np.array_equal(hard.tree.controls, plain.tree.controls)  # the heuristics changed the search
    if hard.success:
        assert validate(maps[1], hard.solution).valid


def test_batch_time_limit_stops_every_map():
    res = plan_instances([easy_instance(), generate_maps(2, 0.1, 1, 0)[0]], bind_variant("NONE", SMALL).config,
                         batch_time_limit=1e-9, progress=False)
    assert [r.reason for r in res] == ["timeout", "timeout"]
    assert all(r.iterations == 0 and r.solution is None and np.isnan(r.cost) for r in res)


def test_a_tiny_per_map_time_limit_stops_a_map_after_one_call():
    steps = EngineConfig().resolved().steps_per_call
    (res,) = plan_instances(generate_maps(2, 0.1, 1, 0), bind_variant("NONE", SMALL).config, time_limit=1e-9,
                            progress=False)
    assert res.reason == "timeout" and res.iterations == steps and res.map_seconds > 0


# 4-robot maps that plain RRT does not solve in 6144 expansions, whose trees grow alike, so a map
# does about the same work per step alone and in a batch (a batch's scan reads to its largest tree).
# Room for about a second of expansions per map, so that on an idle machine a map still ends on
# its time limit, not on a full tree.
SHARE = PlannerConfig(capacity=32768)


@pytest.fixture(scope="module")
def share_maps():
    return generate_maps(4, 0.1, 8, 3)


def test_a_map_gets_the_same_share_alone_and_in_a_batch_of_8(share_maps):
    cfg = bind_variant("NONE", SHARE).config
    # 16384 expansions: enough chunk time that the host's fixed work per call (about 0.1-0.5 s,
    # more on a loaded machine, as under the suite's two workers) cannot outweigh it now that a
    # step takes ~0.05 ms.
    kw = dict(seed=0, max_iterations=16384, progress=False)
    t0 = time.perf_counter()
    batch = plan_instances(share_maps, cfg, **kw)
    wall = time.perf_counter() - t0
    assert all(r.reason == "max_iterations" and r.iterations == 16384 for r in batch)  # lock-step to the end
    (alone,) = plan_instances(share_maps[:1], cfg, **kw)
    _same(alone, batch[0])
    # Batching does not speed up a CPU, so the same work costs about the same share (loose:
    # the machine is shared and loaded).
    assert 1 / 3 < batch[0].map_seconds / alone.map_seconds < 3, (batch[0].map_seconds, alone.map_seconds)
    # The shares add up to the batch's chunk time: at most its wall clock less compilation.
    total, compiled = sum(r.map_seconds for r in batch), max(r.compile_seconds for r in batch)
    assert 0 < compiled < wall and 0.5 * (wall - compiled) < total <= wall - compiled + 1e-3, (total, wall, compiled)


def test_time_limit_is_each_maps_own_share(share_maps):
    cfg = bind_variant("NONE", SHARE).config
    limit = 0.3
    t0 = time.perf_counter()
    batch = plan_instances(share_maps, cfg, seed=0, time_limit=limit, progress=False)
    wall = time.perf_counter() - t0
    (alone,) = plan_instances(share_maps[:1], cfg, seed=0, time_limit=limit, progress=False)
    for r in batch + [alone]:  # within the share (a map stops when its next call would end past it); loose: loaded
        assert r.reason == "timeout" and limit / 2 < r.map_seconds < 1.5 * limit, (r.name, r.reason, r.map_seconds)
    assert wall > len(share_maps) * limit / 2  # eight maps' shares, not one batch clock shared by them


@pytest.mark.parametrize("first, rest, calls", [(0.3, 0.3, (2, 3)), (0.7, 0.1, (2, 3))])
def test_a_map_stops_within_its_share_when_each_call_is_slow(share_maps, monkeypatch, first, rest, calls):
    # Calls made slow on purpose (as a call of policy extensions at 128 robots is seconds long). Under a 1 s limit
    # a map stops when its next call, at the pace of its last, would end past the limit, not one call past it:
    # 0.3 s calls stop after 3 (0.9 s), where the old rule ran a 4th (1.2 s); slower calls on a loaded machine
    # stop it sooner. The first call, the rollout from the root at 128 robots, sets no pace: a 0.7 s first call
    # followed by 0.1 s ones still gets its later calls (at its pace it would have stopped after one).
    from ldh_jax.planner import engine

    real, seen = engine.run_chunk, []

    def slow(*args, **kwargs):
        time.sleep(first if not seen else rest)
        seen.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(engine, "run_chunk", slow)
    steps = EngineConfig().resolved().steps_per_call
    (res,) = plan_instances(share_maps[:1], bind_variant("NONE", SHARE).config, seed=0, time_limit=1.0, progress=False)
    # The rule predicts the next call from the last one's pace, and on a loaded machine (the suite's other worker) a
    # call may run a few percent slower than the one before: 1.01 s was seen in CI. The old rule's fourth call would
    # end at 1.2 s, and the call count below is exact either way.
    assert res.reason == "timeout" and 0.5 < res.map_seconds <= 1.05, (res.reason, res.map_seconds)
    assert res.iterations in tuple(c * steps for c in calls), res.iterations


def _still(obs):
    """An H_s that holds every robot still: an extension never gets nearer its target and runs its full length."""
    import jax.numpy as jnp

    return jnp.zeros(obs.goal.shape[:-1] + (2,), obs.goal.dtype)


# Every iteration an H_s extension of exactly 50 nodes (beta_s 1, no goal targets, no stall stop): 4 per call.
STILL = PlannerConfig(capacity=4096, beta_s=1.0, goal_bias=0.0, stall_steps=10**6, extend_steps=50,
                      extend_goal_steps=50)


@pytest.mark.parametrize("capped", [True, False])
def test_a_call_of_long_extensions_stops_them_at_the_maps_time_left(share_maps, monkeypatch, capped):
    # Extensions made slow on purpose, 2 ms a node (as goal rollouts at 64 robots are): the first call writes
    # 4 x 50 nodes in 0.4 s (and its real work) of a 0.7 s limit and, being the first, sets no pace, so a second
    # call runs. Its step cap (the nodes the time left pays for at the first call's rate, above 2 ms a node: at
    # most 0.3 s / 2 ms = 150) stops its first extension short of 200 nodes; its other H_s picks take
    # ApproxSteer's edge, and the map ends within its share. The limit leaves the first call 0.3 s for its real
    # work, which a loaded machine (the suite's other worker compiling) has taken past 0.1 s. Without the cap
    # (capped=False) the second call writes its 200 nodes too and ends past 0.8 s.
    import jax

    from ldh_jax.planner import engine

    real = engine.run_chunk

    def slow(trees, *args, **kwargs):
        before = int(jax.device_get(trees.steps).sum())
        out = real(trees, *args, **kwargs)
        time.sleep(0.002 * (int(jax.device_get(out.steps).sum()) - before))
        return out

    monkeypatch.setattr(engine, "run_chunk", slow)
    if not capped:
        monkeypatch.setattr(engine.Ledger, "step_caps", lambda self, slots, *_: np.full(len(slots), engine.INT32_MAX))
    _, dist = analytic_heuristics()
    b = bind_variant("BOTH+", STILL, _still, dist, safety=False, guidance=False, perturb=False)
    (res,) = plan_instances(share_maps[:1], b.config, seed=0, time_limit=0.7, progress=False, steer_fn=b.steer_fn,
                            distance_fn=b.distance_fn, engine=EngineConfig(steps_per_call=4), keep_trees=True)
    assert res.reason == "timeout", res.reason
    written = int(res.tree.steps)
    if capped:
        assert 0.4 <= res.map_seconds <= 0.77 and 200 < written < 360, (res.map_seconds, written)
    else:
        assert res.map_seconds >= 0.8 and written == 400, (res.map_seconds, written)


def test_the_chunk_cost_fit_separates_a_calls_work_from_its_nodes():
    from ldh_jax.planner.ledger import fit_costs

    def sums(*chunks):  # (calls k, most nodes w, seconds T) -> the five running sums
        return np.sum([[k * k, k * w, w * w, k * t, w * t] for k, w, t in chunks], axis=0)

    exact = [(1, 200, 0.05 + 0.4), (3, 50, 0.15 + 0.1), (2, 0, 0.1)]  # T = 0.05 k + 0.002 w
    assert fit_costs(sums(*exact)) == pytest.approx((0.05, 0.002))
    assert fit_costs(sums(exact[0])) == pytest.approx((0.0, 0.45 / 200))  # one chunk: T / w, an upper bound
    assert fit_costs(sums(exact[0], (2, 400, 0.9))) == pytest.approx((0.0, 0.45 / 200))  # same nodes per call
    assert fit_costs(sums((2, 0, 0.1))) == pytest.approx((0.05, 0.0))  # no node yet: all of it is calls
    # Noise that would give a negative a: the one-term fit instead (sum w T / sum w^2).
    assert fit_costs(sums((1, 100, 0.1), (1, 200, 0.3))) == pytest.approx((0.0, 70 / 50000))


def test_step_caps_give_every_map_what_the_tightest_time_left_pays_after_the_calls_work():
    from types import SimpleNamespace

    from ldh_jax.planner import PlanOptions
    from ldh_jax.planner.ledger import INT32_MAX, Ledger

    ledger = Ledger.of(3, PlanOptions(time_limit=2.0))
    batch = SimpleNamespace(slots=np.arange(3), live=np.ones(3, bool), iters=np.ones(3, np.int64))
    live = batch.live
    assert not ledger.capped(batch.slots, live) and ledger.step_caps(batch.slots, live).tolist() == [INT32_MAX] * 3
    # Chunks of T = 0.05 k + 0.002 w, w the most nodes a map wrote; each map pays T / 3.
    steps = np.zeros(3, np.int64)
    for calls, wrote, seconds in ((3, [50, 10, 0], 0.25), (2, [0, 0, 0], 0.1), (1, [200, 100, 0], 0.45)):
        steps = steps + wrote
        ledger.charge(batch, seconds, 1, calls, steps)
    assert ledger.spent == pytest.approx([0.8 / 3] * 3)
    assert ledger.costs(3) == pytest.approx((0.05, 0.002))
    # The block's time left is 3 x (2 - 0.8 / 3) = 5.2 s. One call: the last chunk's 0.45 s / 200 nodes binds
    # (2311 nodes); forty calls reserve 2 s first, 3.2 s / 0.002 = 1600.
    assert ledger.capped(batch.slots, live)
    assert ledger.step_caps(batch.slots, live, 1, 1).tolist() == (steps + 2311).tolist()
    assert ledger.step_caps(batch.slots, live, 1, 40).tolist() == (steps + 1600).tolist()
    # One map with less time left (its guidance fields, say) bounds them all: 3 x 0.7333 = 2.2 s.
    ledger.spent[2] += 1.0
    assert ledger.step_caps(batch.slots, live, 1, 1).tolist() == (steps + 977).tolist()
    # A slot not live gets budgets (0, 0); a re-packed smaller batch uses the larger one's model until its own
    # chunks write nodes, and a larger one has none.
    assert ledger.budgets(batch.slots, np.array([True, True, False]), 1, 1)[2].tolist() == [0, 0]
    assert ledger.step_caps(np.arange(2), np.ones(2, bool)).max() < INT32_MAX
    assert ledger.step_caps(np.arange(3).repeat(2), np.ones(6, bool)).tolist() == [INT32_MAX] * 6
    # A last chunk dearer per node than the fit (crowded steps): its own node cost, (0.35 - a) / 100, pays.
    dear = Ledger.of(3, PlanOptions(time_limit=2.0))
    steps = np.zeros(3, np.int64)
    for calls, most, seconds in ((3, 50, 0.25), (2, 0, 0.1), (1, 200, 0.45), (1, 100, 0.35)):
        steps = steps + most
        dear.charge(batch, seconds, 1, calls, steps)
    a, b = dear.costs(3)
    assert (a, b) == pytest.approx((0.05128, 0.002179), rel=1e-3)
    left = 3 * (2.0 - 1.15 / 3)  # 4.85 s
    assert dear.step_caps(batch.slots, live, 1, 40).tolist() == (steps + int((left - 40 * a) / ((0.35 - a) / 100))).tolist()
    assert dear.step_caps(batch.slots, live, 1, 1).tolist() == (steps + int(left / 0.0035)).tolist()  # T / w binds
    free = Ledger.of(3, PlanOptions(max_iterations=10))  # iteration budgets: never a cap
    free.charge(batch, 0.45, 1, 1, np.full(3, 200))
    assert not free.capped(batch.slots, live) and free.step_caps(batch.slots, live).tolist() == [INT32_MAX] * 3


def test_unknown_variant_and_missing_heuristic():
    with pytest.raises(ValueError, match="unknown variant"):
        bind_variant("FAST", SMALL)
    with pytest.raises(ValueError, match="needs a steer_fn"):
        bind_variant("STEER", SMALL)


def test_heuristic_variant_is_batch_independent_too():
    steer, dist = analytic_heuristics()
    b = bind_variant("BOTH", SMALL, steer, dist)
    maps = generate_maps(2, 0.1, 3, 0) + [easy_instance()]
    kw = dict(steer_fn=b.steer_fn, distance_fn=b.distance_fn, seed=2, max_iterations=100, progress=False)
    batch = plan_instances(maps, b.config, **kw)
    (alone,) = plan_instances(maps[:1], b.config, **kw)
    _same(alone, batch[0])


def test_learned_heads_plan_the_same_with_and_without_the_encoding_cache():
    # The shipped heads are split heads: by default the trees cache their encodings per
    # node. Off (the old path) and on must give the same plans; too little memory turns
    # the cache off and says so.
    from ldh_jax.learned.checkpoints import load_distance, load_steer

    b = bind_variant("BOTH", SMALL, load_steer(None), load_distance(None))
    maps = [easy_instance(), generate_maps(2, 0.1, 1, 0)[0]]
    kw = dict(steer_fn=b.steer_fn, distance_fn=b.distance_fn, seed=1, max_iterations=100, progress=False)
    notes = []
    cached = plan_instances(maps, b.config, log=notes.append, **kw)
    width = b.steer_fn.encoding_width + b.distance_fn.encoding_width  # both shipped heads are cached
    assert any(f"encoding cache {width} floats" in n for n in notes), notes
    plain = plan_instances(maps, b.config, engine=EngineConfig(node_cache=False), **kw)
    for x, y in zip(cached, plain):
        _same(x, y)
    assert cached[0].success
    need = estimate_memory(2, 2, 8, b.config, EngineConfig())  # fits without the cache, not with it
    notes = []
    short = plan_instances(maps, b.config, log=notes.append, engine=EngineConfig(memory_limit_gb=1.01 * need / 1e9), **kw)
    assert any("node encoding cache off" in n for n in notes), notes
    for x, y in zip(short, plain):
        _same(x, y)


def _compiled_names(fn) -> list[str]:
    """The programs XLA compiles while ``fn()`` runs (jax_log_compiles, restored after)."""
    import logging

    import jax

    names = []

    class Names(logging.Handler):
        def emit(self, record):
            msg = record.getMessage()
            if msg.startswith("Compiling "):
                names.append(msg.split(" ")[1])

    logger, handler = logging.getLogger("jax._src.interpreters.pxla"), Names()
    logger.addHandler(handler)
    propagate, logger.propagate = logger.propagate, False
    jax.config.update("jax_log_compiles", True)
    try:
        fn()
    finally:
        jax.config.update("jax_log_compiles", False)
        logger.propagate = propagate
        logger.removeHandler(handler)
    return names


def test_opening_a_batch_compiles_no_program_per_array():
    # A batch's problems, budgets and trees are built on the host and placed in one transfer, its
    # trees by one jitted init: a new batch size compiles the keys' stack, the init and the read of
    # a finished tree, never one small program per array (as eager jnp work would, in every process).
    # No iterations, so no planner kernel; a capacity of its own, so the shapes are new here.
    cfg = bind_variant("NONE", PlannerConfig(capacity=328)).config
    maps = generate_maps(2, 0.1, 5, 0)
    plan_instances(maps[:1], cfg, max_iterations=0, progress=False)  # the per-process key derivation
    names = _compiled_names(lambda: plan_instances(maps[1:], cfg, max_iterations=0, progress=False))
    assert "jit(_init_trees)" in names, names  # new shapes: the check is live
    assert set(names) <= {"jit(stack)", "jit(_init_trees)", "jit(_take_slot)"}, names


def test_a_plan_with_loaded_heads_compiles_its_kernel_once():
    # A loaded head's parameters are committed to the device, so every chunk's trees come back
    # committed; the first chunk's arguments are committed too, or its kernel (the same program
    # with other argument placements) would be compiled a second time by the second chunk. A
    # capacity of its own (832: above the goal extension's 800 slots) keeps other tests' kernels out of
    # the count; one map, no re-pack.
    from ldh_jax.learned.checkpoints import load_distance, load_steer
    from ldh_jax.planner import run_chunk

    # BOTH+ (bare policy extensions: guided, this map ends at the first rollout): its trees also carry which
    # nodes' goal rollouts they hold.
    b = bind_variant("BOTH+", PlannerConfig(capacity=832), load_steer(None), load_distance(None), safety=False,
                     guidance=False, perturb=False)
    before = run_chunk._cache_size()
    (res,) = plan_instances(generate_maps(8, 0.2, 6, 1)[3:4], b.config, steer_fn=b.steer_fn, distance_fn=b.distance_fn,
                            seed=0, max_iterations=192, progress=False)
    assert res.iterations > 64, "more than one call of 64 steps"
    assert run_chunk._cache_size() - before == 1


def test_one_kernel_per_search_mode_serves_every_tree_size():
    # The nearest searches loop over the live tiles with a traced trip count, so a tree that
    # grows through several size classes (1k, 4k, 16k) compiles one kernel while it searches
    # step by step and one once it searches ahead, not one per class. A capacity of its own
    # (18,000: not a multiple of either tile, so the scan and the pass each end in a tail) keeps
    # other tests' kernels out of the count. The trees are
    # those of the step-by-step scan alone, bit for bit.
    from ldh_jax.planner import run_chunk

    cfg = bind_variant("NONE", PlannerConfig(capacity=18_000)).config
    maps = generate_maps(4, 0.1, 1, 0)
    kw = dict(seed=0, max_iterations=9000, progress=False)
    before = run_chunk._cache_size()
    (ahead,) = plan_instances(maps, cfg, engine=EngineConfig(nn="ahead"), **kw)
    assert ahead.nodes > 4096, "the tree should pass the 4k size class"
    assert run_chunk._cache_size() - before == 2  # step by step below 2k, then ahead
    (brute,) = plan_instances(maps, cfg, engine=EngineConfig(nn="brute"), **kw)
    assert run_chunk._cache_size() - before == 3
    _same(ahead, brute)


def test_a_capacity_below_the_longest_extension_is_refused():
    steer, dist = analytic_heuristics()
    b = bind_variant("BOTH+", PlannerConfig(capacity=320), steer, dist)
    with pytest.raises(ValueError, match="capacity 320 must be >= the longest policy extension"):
        plan_instances(generate_maps(2, 0.1, 1, 0), b.config, steer_fn=b.steer_fn, distance_fn=b.distance_fn,
                       max_iterations=10, progress=False)


def test_crowds_get_shorter_calls_and_their_search_ahead_covers_one_call():
    from ldh_jax.planner.engine import call_length

    plus = bind_variant("BOTH+", PlannerConfig(), *analytic_heuristics()).config
    default = EngineConfig().resolved()
    for n, steps in ((4, 64), (16, 16), (64, 4), (128, 2)):
        e = call_length(EngineConfig(), plus, n)
        assert (e.steps_per_call, e.ahead_steps) == (min(steps, default.steps_per_call),
                                                     min(default.ahead_steps, steps)), n
    assert call_length(EngineConfig(), PlannerConfig(), 128).steps_per_call == default.steps_per_call  # one edge a step
    assert call_length(EngineConfig(steps_per_call=32), plus, 128).steps_per_call == 32  # set by hand: kept
