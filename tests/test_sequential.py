"""Sequential planner: exact moving-obstacle checks, per-robot goals, partial plans, the swap example."""

import numpy as np
import pytest

from ldh_jax.planner import PlannerConfig
from ldh_jax.problem import load_instance
from ldh_jax.sequential import plan_sequential, robot_instance
from ldh_jax.solution import load_solution
from ldh_jax.validate import validate
from test_problem import EXAMPLES

NONE = PlannerConfig(beta_s=0.0, beta_d=0.0, capacity=8192)


def test_robot_instance_is_single_robot():
    inst = load_instance(EXAMPLES / "window4_double_integrator.yaml")
    one = robot_instance(inst, 2)
    assert one.num_robots == 1 and one.goal_threshold == pytest.approx(inst.goal_radius)
    np.testing.assert_array_equal(one.starts[0], inst.starts[2])


def test_swap2_sequential_solution_validates():
    inst = load_instance(EXAMPLES / "swap2_double_integrator.yaml")
    res = plan_sequential([inst], NONE, seed=0, max_iterations=60_000, progress=False)[0]
    assert res.success, res.reason
    sol = res.solution
    assert not sol.shared_grid and sol.goal_mode == "per_robot"
    rep = validate(inst, sol)
    assert rep.valid, rep.errors
    # Robot 1 was planned around robot 0's fixed trajectory: never closer than the discs allow.
    assert rep.min_pair_distance >= 0.3


def test_failed_robot_stops_the_map_and_leaves_a_partial_plan():
    inst = load_instance(EXAMPLES / "swap2_double_integrator.yaml")
    res = plan_sequential([inst], NONE, seed=0, max_iterations=5, progress=False)[0]
    assert not res.success and res.reason.startswith("robot 0")
    assert res.solution is None and res.partial is not None and not res.partial.success
    assert len(res.partial.robots) == 2 and len(res.partial.robots[1].actions) == 0


def test_swap_example_joint_solves_sequential_trapped(tmp_path):
    from experiments.swap import run_swap

    rows = run_swap(str(tmp_path), variant="NONE", seed=0, time_limit=300, max_iterations=150_000)
    joint, seq = rows
    assert joint["success"] and joint["uses_alcove"]
    assert not seq["success"] and seq["reason"].startswith("robot 1")
    from experiments.swap import INSTANCE

    inst = load_instance(INSTANCE)
    assert validate(inst, load_solution(tmp_path / "joint.yaml")).valid
    for name in ("swap.png", "swap.gif", "swap.md"):
        assert (tmp_path / name).exists()
