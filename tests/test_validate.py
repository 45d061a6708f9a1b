"""Validator verdicts on hand-made valid and invalid solutions."""

import dataclasses
import pathlib
import subprocess
import sys

import numpy as np
import yaml

from ldh_jax.instances.problem import Instance, load_instance
from ldh_jax.exact.reference import euler_step
from ldh_jax.instances.solution import RobotTrajectory, Solution, load_solution, save_solution
from ldh_jax.exact.validator import validate
from trajectories import follow_waypoints, swap2_waypoints

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def euler(start, actions, dts):
    xs = [np.asarray(start, float)]
    for a, dt in zip(actions, dts):
        xs.append(euler_step(xs[-1], np.asarray(a, float), dt))
    return np.stack(xs)


def make_instance(starts, goals, boxes=(), size=8.0, radius=0.125):
    n = len(starts)
    lo = np.array([b[0] for b in boxes], float).reshape(-1, 2)
    hi = np.array([b[1] for b in boxes], float).reshape(-1, 2)
    return Instance(np.zeros(2), np.full(2, size), lo, hi, np.asarray(starts, float), np.asarray(goals, float),
                    ("double_integrator",) * n, np.full(n, radius), np.full(n, 0.5), np.full(n, 0.5))


def joint(trajs, dts):
    states = np.stack(trajs, axis=1)
    actions = np.stack([np.diff(t[:, 2:], axis=0) / np.asarray(dts)[:, None] for t in trajs], axis=1)
    return Solution.from_joint(states, actions, dts)


def test_hand_built_swap_is_valid():
    inst = load_instance(EXAMPLES / "swap2_double_integrator.yaml")
    rep = validate(inst, load_solution(EXAMPLES / "swap2_solution.yaml"))
    assert rep.valid, rep.errors
    assert rep.min_pair_distance > 0.3 and rep.max_speed <= 0.5 + 1e-6


def test_tunnelling_through_a_thin_wall_is_caught():
    # Robot 0 coasts at 0.5 m/s through a 5 cm wall; each node is clear of it.
    wall = ((1.975, 0.0), (2.025, 3.0))
    r0 = euler([1.8, 1.0, 0.5, 0.0], [[0, 0]], [0.75])
    r1 = euler([6.0, 6.0, 0.0, 0.0], [[0, 0]], [0.75])
    inst = make_instance([r0[0], r1[0]], [r0[-1], r1[-1]], [wall])
    rep = validate(inst, joint([r0, r1], [0.75]))
    assert not rep.valid
    assert "robot 0, edge 0" in rep.errors[0] and "obstacle" in rep.errors[0]
    # The same motion without the wall is valid.
    assert validate(dataclasses.replace(inst, box_lo=np.zeros((0, 2)), box_hi=np.zeros((0, 2))),
                    joint([r0, r1], [0.75])).valid


def test_robots_crossing_between_nodes_are_caught():
    r0 = euler([2.0, 2.0, 0.5, 0.0], [[0, 0]], [0.75])
    r1 = euler([2.375, 2.0, -0.5, 0.0], [[0, 0]], [0.75])
    inst = make_instance([r0[0], r1[0]], [r0[-1], r1[-1]])
    rep = validate(inst, joint([r0, r1], [0.75]))
    assert not rep.valid and "collides with robot 1" in rep.errors[0]
    assert rep.min_pair_distance < 0.01


def test_velocity_over_the_limit():
    r0 = euler([1.0, 1.0, 0.4, 0.0], [[0.4, 0.0]], [0.5])  # ends at 0.6 m/s
    r1 = euler([5.0, 5.0, 0.0, 0.0], [[0, 0]], [0.5])
    inst = make_instance([r0[0], r1[0]], [[r0[-1][0], 1.0, 0.5, 0.0], r1[-1]])
    rep = validate(inst, joint([r0, r1], [0.5]))
    assert not rep.valid and any("speed 0.6000 exceeds" in e for e in rep.errors)


def test_wrong_start_dynamics_cost_and_goal():
    inst = load_instance(EXAMPLES / "swap2_double_integrator.yaml")
    sol = load_solution(EXAMPLES / "swap2_solution.yaml")
    r = sol.robots[0]
    moved = dataclasses.replace(r, states=r.states + np.array([0.3, 0.0, 0.0, 0.0]))
    rep = validate(inst, dataclasses.replace(sol, robots=(moved, sol.robots[1])))
    assert not rep.valid and "does not match the instance start" in rep.errors[0]

    kinked = r.states.copy()
    kinked[10, 0] += 0.05
    rep = validate(inst, dataclasses.replace(sol, robots=(dataclasses.replace(r, states=kinked), sol.robots[1])))
    assert not rep.valid and "Euler model" in rep.errors[0]

    rep = validate(inst, dataclasses.replace(sol, cost=sol.computed_cost * 0.5))
    assert not rep.valid and "reported cost" in rep.errors[0]

    far = dataclasses.replace(inst, goals=inst.goals + np.array([0.0, 1.5, 0.0, 0.0]))
    rep = validate(far, sol)
    assert not rep.valid and "goal set" in rep.errors[0]


def test_partial_solution_is_reported_not_counted():
    inst = load_instance(EXAMPLES / "swap2_double_integrator.yaml")
    sol = load_solution(EXAMPLES / "swap2_solution.yaml")
    cut = tuple(RobotTrajectory(r.states[:20], r.actions[:19], r.durations[:19]) for r in sol.robots)
    rep = validate(inst, dataclasses.replace(sol, robots=cut, success=False, cost=None))
    assert rep.valid and not rep.success_flag
    assert rep.summary().startswith("PARTIAL")


def test_per_robot_durations_and_parking():
    # Sequential-style plan: robot 0 finishes early and parks on robot 1's later path.
    r0 = euler([1.0, 1.0, 0.0, 0.0], [[0.5, 0.0], [-0.5, 0.0]], [1.0, 1.0])  # parks at (1.5, 1.0) from t = 2
    a1 = np.array([[0.0, -0.5], [0.0, 0.0], [0.0, 0.5]])
    r1 = euler([1.5, 3.0, 0.0, 0.0], a1, [1.0, 4.0, 1.0])  # passes x = 1.5 downwards to y = 0.5
    inst = make_instance([r0[0], r1[0]], [r0[-1], r1[-1]])
    a0 = np.diff(r0[:, 2:], axis=0) / 1.0
    sol = Solution((RobotTrajectory(r0, a0, np.array([1.0, 1.0])),
                    RobotTrajectory(r1, a1, np.array([1.0, 4.0, 1.0]))), shared_grid=False)
    rep = validate(inst, sol)
    # Robot 1 moves down through y = 1.0 while robot 0 sits parked at (1.5, 1.0).
    assert not rep.valid and "collides" in rep.errors[0]
    assert rep.errors[0].startswith("robot 0") or rep.errors[0].startswith("robot 1")
    shifted = dataclasses.replace(inst, starts=inst.starts + [[0, 0, 0, 0], [1.0, 0, 0, 0]],
                                  goals=inst.goals + [[0, 0, 0, 0], [1.0, 0, 0, 0]])
    ok = Solution((sol.robots[0], dataclasses.replace(sol.robots[1], states=r1 + [1.0, 0, 0, 0])), shared_grid=False)
    assert validate(shifted, ok).valid


def test_file_round_trip_is_exact(tmp_path):
    inst = load_instance(EXAMPLES / "swap2_double_integrator.yaml")
    sol = follow_waypoints(inst, swap2_waypoints())
    save_solution(sol, tmp_path / "s.yaml")
    again = load_solution(tmp_path / "s.yaml")
    for a, b in zip(sol.robots, again.robots):
        np.testing.assert_array_equal(a.states, b.states)
    assert validate(inst, again).valid


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "ldh_jax.validate", *map(str, args)], capture_output=True, text=True)


def run_in_process(capsys, *args):
    """The CLI's ``main`` in this process: its exit code, stdout and stderr (no interpreter start)."""
    from ldh_jax.validate import main

    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, out.out, out.err)


def test_cli_exit_codes(tmp_path, capsys):
    # Exit 0 and 1 as real process exits; the input errors (exit 2) in process, since
    # tests/test_fuzz_inputs.py checks exit 2 of this CLI as a subprocess.
    inst_path = EXAMPLES / "swap2_double_integrator.yaml"
    r = run_cli(inst_path, EXAMPLES / "swap2_solution.yaml")
    assert r.returncode == 0 and r.stdout.startswith("VALID") and "min_pair_distance" in r.stdout

    data = yaml.safe_load((EXAMPLES / "swap2_solution.yaml").read_text())
    data["cost"] = 99.0
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(data))
    r = run_cli(inst_path, tmp_path / "bad.yaml")
    assert r.returncode == 1 and r.stdout.startswith("INVALID") and "reported cost" in r.stdout

    data["result"][0]["states"][3][0] = float("nan")
    (tmp_path / "nan.yaml").write_text(yaml.safe_dump(data))
    r = run_in_process(capsys, inst_path, tmp_path / "nan.yaml")
    assert r.returncode == 2 and "result[0].states" in r.stderr and "Traceback" not in r.stderr

    data = yaml.safe_load((EXAMPLES / "swap2_solution.yaml").read_text())
    data["result"][1]["actions"] = data["result"][1]["actions"][:-1]
    (tmp_path / "short.yaml").write_text(yaml.safe_dump(data))
    r = run_in_process(capsys, inst_path, tmp_path / "short.yaml")
    assert r.returncode == 2 and "result[1]" in r.stderr

    (tmp_path / "garbage.yaml").write_text("result: [unclosed")
    r = run_in_process(capsys, inst_path, tmp_path / "garbage.yaml")
    assert r.returncode == 2 and "malformed YAML" in r.stderr


def test_wrong_robot_count():
    inst = load_instance(EXAMPLES / "window4_double_integrator.yaml")
    rep = validate(inst, load_solution(EXAMPLES / "swap2_solution.yaml"))
    assert not rep.valid and "2 robots" in rep.errors[0]
