"""Solutions on db-CBS's fixed step (ldh_jax.exact.export): a plan off the step is refused with its reason. The
exported files of a real run are read back and checked in tests/test_examples.py."""

from __future__ import annotations

import numpy as np
import pytest

from ldh_jax.exact.export import ExportError, fixed_step
from ldh_jax.instances.problem import load_instance
from ldh_jax.instances.solution import Solution

SWAP = "examples/swap2_double_integrator.yaml"


def test_a_plan_off_the_fixed_step_is_refused_with_its_reason():
    inst = load_instance(SWAP)
    x = np.repeat(inst.starts[None], 2, axis=0)
    sol = Solution.from_joint(x, np.zeros((1, 2, 2)), [0.37])
    with pytest.raises(ExportError, match="not all 0.1 s"):
        fixed_step(inst, sol)


def test_a_plan_on_the_step_settles_every_robot_on_its_goal():
    import dataclasses

    inst = load_instance(SWAP)
    # Both robots start 0.3 m short of their goals, at rest; the plan holds them one step, then the settle brings
    # them home, validated.
    near = inst.goals.copy()
    near[:, 0] -= 0.3 * np.sign(inst.goals[:, 0] - inst.starts[:, 0])
    inst = dataclasses.replace(inst, starts=near)
    sol = Solution.from_joint(np.stack([near, near]), np.zeros((1, 2, 2)), [0.1])
    out = fixed_step(inst, sol)
    final = np.stack([r.states[-1] for r in out.robots])
    np.testing.assert_allclose(final[:, :2], inst.goals[:, :2], atol=5e-3)
    assert np.all(np.linalg.norm(final[:, 2:], axis=-1) <= 5e-3)
    assert out.meta["export"] == "dbcbs" and out.meta["settle_steps"] > 0
