"""A three-type mixed team (three radii and acceleration limits) in one instance file: planned by BOTH+ as
``plan --variant BOTH+`` binds it, its plan accepted by both validators, and drawn."""

from __future__ import annotations

import numpy as np

from ldh_jax.exact import reference
from ldh_jax.exact.validator import validate
from ldh_jax.instances.problem import load_instance
from ldh_jax.learned.checkpoints import load_default_heads
from ldh_jax.planner import PlannerConfig, PlanOptions, bind_variant, plan_instances

MIXED = "examples/mixed3_double_integrators.yaml"


def test_a_three_type_team_is_planned_validated_and_drawn(tmp_path):
    inst = load_instance(MIXED)
    assert len(set(inst.robot_types)) == 3
    assert len(set(inst.radius.tolist())) == 3 and len(set(inst.max_acceleration.tolist())) == 3
    steer, dist = load_default_heads()
    b = bind_variant("BOTH+", PlannerConfig(), steer, dist)  # the default capacity, as tests/test_examples.py plans it
    (res,) = plan_instances([inst], b.config, PlanOptions(seed=0, max_iterations=400, progress=False),
                            steer_fn=b.steer_fn, distance_fn=b.distance_fn)
    assert res.success, (res.reason, res.iterations)
    report = validate(inst, res.solution)  # the JAX kernels and the float64 reference, each robot its own size
    assert report.valid, report.errors
    ref = reference.validate(inst, res.solution)
    assert ref.valid and ref.min_pair_distance > 0.125 + 0.15 - 1e-9  # the two smallest robots' discs apart
    for i, r in enumerate(res.solution.robots):  # each robot within its own bounds
        assert np.all(np.linalg.norm(r.actions, axis=-1) <= inst.max_acceleration[i] * (1 + 1e-6))
        assert np.all(np.linalg.norm(r.states[:, 2:], axis=-1) <= inst.max_velocity[i] * (1 + 1e-6))
    from ldh_jax.instances.viz import figure, save_figure

    path = tmp_path / "mixed.png"
    save_figure(figure(inst, res.solution), str(path))
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
