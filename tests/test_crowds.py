"""64 robots on the paper's 8 m maps, as users run them: BOTH+ as ``plan --variant BOTH+`` binds it.

Held-out 64-robot maps (the validation seed's, free placement) on which the guided policy's first rollout
from the start does not reach the goal set: the search must solve it later (``rescued``), within an
iteration budget, so the outcome does not depend on the machine's speed. It can depend on its instruction
set: 64 robots rolled out over hundreds of steps can differ in the last bits between CPUs, and the
validation seed's map 7, rescued within the budget on the machine this test was written on, was not on an
AVX2-only one. Map 8 is rescued on both. The trees grow past the first size class,
where the search ahead engages, so every path a user's run takes at this size runs here: guidance, the
layer, perturbations, the pass ahead and its goal list, and the shorter calls of crowds
(engine.call_length).
"""

from __future__ import annotations

from ldh_jax.exact.validator import validate
from ldh_jax.generate import VALIDATION_SEED, generate_maps
from ldh_jax.learned.checkpoints import load_default_heads
from ldh_jax.planner import EngineConfig, PlannerConfig, PlanOptions, bind_variant, plan_instances
from ldh_jax.planner.engine import size_class

ITERATIONS = 40


def test_both_plus_rescues_64_robot_maps_whose_first_rollout_jams():
    maps = generate_maps(64, 0.1, 9, VALIDATION_SEED, placement="free")
    maps = [maps[1], maps[8]]  # map 1: the first rollout solves it; map 8: it jams
    steer, dist = load_default_heads()
    b = bind_variant("BOTH+", PlannerConfig(), steer, dist)
    assert b.config.perturb and b.config.guidance is not None
    res = plan_instances(maps, b.config, PlanOptions(seed=0, max_iterations=ITERATIONS, progress=False, batch=1),
                         steer_fn=b.steer_fn, distance_fn=b.distance_fn)
    assert [r.first_rollout for r in res] == ["solved", "timeout"], [r.first_rollout for r in res]
    assert res[0].success and res[0].solution_iteration == 1
    rescued = [r for r in res[1:] if r.success]
    assert len(rescued) == 1, [(r.name, r.iterations, r.success) for r in res]
    assert all(1 < r.solution_iteration <= ITERATIONS for r in rescued)
    # Past the first size class (1k): the search ahead engages there (its threshold, 2048, is a size class's).
    assert size_class(max(r.nodes for r in res), PlannerConfig().capacity) >= EngineConfig().ahead_min_prefix
    for inst, r in zip(maps, res):
        if r.success:
            report = validate(inst, r.solution)
            assert report.valid, report.errors
