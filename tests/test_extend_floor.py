"""BOTH+ must keep beating its own policy: solved maps on fixed 16-robot held-out maps.

The maps are the evaluation seed's first 16-robot, 10% maps (no training set draws from it).
An iteration budget makes the count the same on every machine. The floor sits at what the
shipped heads measured here (see FLOOR), and the closed-loop policy behind the same safety
layer runs on the same maps in the same test: BOTH+ may never solve fewer.
"""

from __future__ import annotations

import numpy as np

from ldh_jax.generate import EVAL_SEED, generate_maps
from ldh_jax.learned.checkpoints import load_default_heads
from ldh_jax.planner import PlannerConfig, PlanOptions, bind_variant, plan_instances
from ldh_jax.learned.policy import RolloutConfig
from ldh_jax.learned.safety import SafetyConfig, with_safety
from ldh_jax.exact.validator import validate
from train.rollout import rollout_instances

MAPS = 6
ITERATIONS = 40
# One prefix tier (the capacity) keeps this to one compiled kernel at 16 robots; the first
# goal extension (800 steps) fits in it.
CONFIG = PlannerConfig(capacity=2048, tier_base=2048)
FLOOR = 5  # measured with the shipped heads: 5 of these 6 maps, each at its first iteration (the policy alone: 5)


def test_both_plus_solves_fixed_16_robot_maps_at_least_as_often_as_its_policy():
    maps = generate_maps(16, 0.1, MAPS, EVAL_SEED)
    steer, dist = load_default_heads()
    b = bind_variant("BOTH+", CONFIG, with_safety(steer), dist)
    res = plan_instances(maps, b.config, PlanOptions(seed=0, max_iterations=ITERATIONS, progress=False, batch=MAPS),
                         steer_fn=b.steer_fn, distance_fn=b.distance_fn)
    solved = sum(r.success for r in res)
    for inst, r in zip(maps, res):
        if r.success:
            assert validate(inst, r.solution).valid
    policy = sum(bool(r.success) for r, _ in rollout_instances(steer, maps, RolloutConfig(safety=SafetyConfig()),
                                                               batch=MAPS))
    assert solved >= FLOOR, f"BOTH+ solved {solved}/{MAPS} fixed 16-robot maps in {ITERATIONS} iterations"
    assert solved >= policy, f"BOTH+ ({solved}) below its own policy alone ({policy})"
    assert np.all([r.iterations <= ITERATIONS for r in res])
