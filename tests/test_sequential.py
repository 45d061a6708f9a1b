"""Sequential planner: exact moving-obstacle checks, per-robot goals, partial plans, the swap example."""

import numpy as np
import pytest

from ldh_jax.planner import PlannerConfig
from ldh_jax.instances.problem import load_instance
from ldh_jax.planner.sequential import plan_sequential, robot_instance
from ldh_jax.instances.solution import load_solution
from ldh_jax.exact.validator import validate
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
    assert res.map_seconds > 0 and res.compile_seconds >= 0 and res.wall_time >= res.map_seconds
    sol = res.solution
    assert not sol.shared_grid and sol.goal_mode == "per_robot"
    rep = validate(inst, sol)  # the parked robot must stay clear of the later crossing
    assert rep.valid, rep.errors
    # Robot 1 was planned around robot 0's fixed trajectory: never closer than the discs allow.
    assert rep.min_pair_distance >= 0.3


def test_the_time_limit_is_the_maps_own_over_all_its_robots():
    inst = load_instance(EXAMPLES / "swap2_double_integrator.yaml")
    (res,) = plan_sequential([inst], NONE, seed=0, time_limit=1e-9, progress=False)
    assert res.reason == "robot 0: timeout" and res.map_seconds > 0  # one call, then its budget is spent
    (res,) = plan_sequential([inst], NONE, seed=0, batch_time_limit=1e-9, progress=False)
    assert res.reason == "timeout" and res.iterations == 0  # the batch clock ran out before robot 0


def test_failed_robot_stops_the_map_and_leaves_a_partial_plan():
    inst = load_instance(EXAMPLES / "swap2_double_integrator.yaml")
    res = plan_sequential([inst], NONE, seed=0, max_iterations=5, progress=False)[0]
    assert not res.success and res.reason.startswith("robot 0")
    assert res.solution is None and res.partial is not None and not res.partial.success
    assert len(res.partial.robots) == 2 and len(res.partial.robots[1].actions) == 0


def test_swap_example_joint_solves_sequential_trapped(tmp_path):
    from experiments.swap import run_swap

    # Seed 212: the joint planner solves at 9,390 iterations (seed 0 needs 138,599), so a 12k budget (the
    # sequential planner spends all of it on robot 1) keeps the run short.
    rows = run_swap(str(tmp_path), variant="NONE", seed=212, time_limit=300, max_iterations=12_000)
    joint, seq = rows
    assert joint["success"] and joint["uses_alcove"]
    assert not seq["success"] and seq["reason"].startswith("robot 1")
    from experiments.swap import INSTANCE

    inst = load_instance(INSTANCE)
    assert validate(inst, load_solution(tmp_path / "joint.yaml")).valid
    for name in ("swap.png", "swap.gif", "swap.md"):
        assert (tmp_path / name).exists()


def test_a_later_robot_does_not_park_where_an_earlier_one_passes_later():
    # An earlier robot creeps through (4, 4) around t = 50 s; the later robot's goal is right
    # there and 1.2 m from its start, so it could arrive (and park for good) long before.
    from ldh_jax.exact.moving import from_trajectories
    from ldh_jax.planner import plan_batch
    from ldh_jax.instances.problem import Instance, jax_tree_stack
    from ldh_jax.instances.solution import RobotTrajectory, Solution

    states = np.array([[4.0, 1.5 + 0.05 * k, 0.0, 0.05] for k in range(61)])
    earlier = RobotTrajectory(states, np.zeros((60, 2)), np.ones(60))
    inst = Instance(np.zeros(2), np.full(2, 8.0), np.zeros((0, 2)), np.zeros((0, 2)),
                    np.array([states[0], [5.2, 4.0, 0.0, 0.0]]), np.array([states[-1], [4.0, 4.0, 0.0, 0.0]]),
                    ("double_integrator",) * 2, np.full(2, 0.125), np.full(2, 0.5), np.full(2, 0.5))
    moving = jax_tree_stack([from_trajectories([earlier], [0.125], max_nodes=64)])
    res = plan_batch([robot_instance(inst, 1)], NONE, seed=0, max_iterations=60_000, progress=False,
                     keep_trees=False, moving=moving)[0]
    assert res.success, res.reason
    later = res.solution.robots[0]
    sol = Solution((earlier, later), shared_grid=False, goal_mode="per_robot")
    rep = validate(inst, sol)  # the parked robot must stay clear of the later crossing
    assert rep.valid, rep.errors
