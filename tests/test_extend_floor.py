"""BOTH+ must keep beating its own policy: solved maps on fixed 16-robot held-out maps.

The maps are the evaluation seed's first 16-robot maps (no training set draws from it): at 10%
obstacles for BOTH+ as the paper's mixing plus extensions, at 20% for BOTH+ with geodesic guidance
(the command line's default), where walls stop the plain policy. An iteration budget makes the
count the same on every machine. Each floor sits at what the shipped heads measured here (see
CASES), and the closed-loop policy behind the same safety layer runs on the same maps in the same
test, without and with guidance: BOTH+ may never solve fewer.
"""

from __future__ import annotations

import numpy as np
import pytest

from ldh_jax.generate import EVAL_SEED, generate_maps
from ldh_jax.learned.checkpoints import load_default_heads
from ldh_jax.learned.guidance import GuidanceConfig
from ldh_jax.planner import PlannerConfig, PlanOptions, bind_variant, plan_instances
from ldh_jax.learned.policy import RolloutConfig
from ldh_jax.learned.safety import SafetyConfig, with_safety
from ldh_jax.exact.validator import validate
from train.rollout import rollout_instances

MAPS = 6
ITERATIONS = 40
# A small capacity keeps each case's kernel small at 16 robots; the first goal extension (800 steps)
# fits in it.
CONFIG = PlannerConfig(capacity=2048)
# (density, guidance, floor): the floors measured with the shipped heads on these 6 maps.
CASES = {"plain": (0.1, None, 5),  # 5 of 6, each at its first iteration (the policy alone: 5)
         "guided": (0.2, GuidanceConfig(), 5)}  # 5 of 6 (the policy alone: 2; guided: 5)


@pytest.mark.parametrize("case", sorted(CASES))
def test_both_plus_solves_fixed_16_robot_maps_at_least_as_often_as_its_policy(case):
    density, guidance, floor = CASES[case]
    maps = generate_maps(16, density, MAPS, EVAL_SEED)
    steer, dist = load_default_heads()
    b = bind_variant("BOTH+", CONFIG.replace(guidance=guidance), with_safety(steer), dist)
    res = plan_instances(maps, b.config, PlanOptions(seed=0, max_iterations=ITERATIONS, progress=False, batch=MAPS),
                         steer_fn=b.steer_fn, distance_fn=b.distance_fn)
    solved = sum(r.success for r in res)
    for inst, r in zip(maps, res):
        if r.success:
            assert validate(inst, r.solution).valid
    policy = {g: sum(bool(r.success) for r, _ in rollout_instances(
        steer, maps, RolloutConfig(safety=SafetyConfig(), guidance=g), batch=MAPS)) for g in {None, guidance}}
    assert solved >= floor, f"BOTH+ ({case}) solved {solved}/{MAPS} fixed 16-robot maps in {ITERATIONS} iterations"
    assert solved >= max(policy.values()), f"BOTH+ ({case}, {solved}) below its own policy alone ({policy})"
    assert np.all([r.iterations <= ITERATIONS for r in res])
