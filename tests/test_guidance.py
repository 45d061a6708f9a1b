"""Geodesic guidance (ldh_jax.learned.guidance): the fields, the waypoints, the guided closed loop and BOTH+."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from ldh_jax.exact.validator import validate
from ldh_jax.instances.problem import stack_problems, to_problem
from ldh_jax.learned.guidance import GuidanceConfig, map_fields, robot_cost_to_go, waypoints, with_fields
from ldh_jax.learned.policy import RolloutConfig, make_rollout_fn
from ldh_jax.learned.safety import SafetyConfig
from ldh_jax.planner import PlannerConfig, analytic_heuristics, bind_variant, pd_steer, plan_instances
from planner_cases import make_instance

CFG = GuidanceConfig()  # 60 cells of 0.1 m on the 6 m side; waypoints 10 cells ahead


def wall_instance():
    """One robot, its goal behind a wall that is open at the top: straight toward the goal is a dead end."""
    return make_instance([[1, 1, 0, 0]], [[5, 1, 0, 0]], boxes=[(2.5, 0.0, 3.0, 3.0)], size=(6.0, 4.0), name="wall")


def test_fields_are_path_lengths_around_the_boxes():
    inst = wall_instance()
    field, h = map_fields(to_problem(inst), CFG)
    assert field.shape == (1, 60, 60) and h == pytest.approx(0.1)
    f = field[0]
    cell = lambda x, y: f[int(round(x / h, 6)), int(round(y / h, 6))]  # noqa: E731
    src = np.array(np.unravel_index(np.argmin(f), f.shape))
    assert f.min() < h and np.linalg.norm((src + 0.5) * h - [5.0, 1.0]) < h  # the field starts at the goal
    assert np.isinf(cell(2.75, 1.0)) and np.isinf(cell(0.05, 1.0))  # inside the box; closer to a wall than r
    # From the start the path goes over the wall's top (y = 3 + r), not through it: the shortest such path,
    # up to the octile grid's excess over straight lines (at most 8%).
    over = np.hypot(1.5, 2.125) + 0.5 + np.hypot(2.0, 2.125)
    assert over - 0.1 < cell(1.0, 1.0) < 1.09 * over
    # Cost-to-go never increases along the waypoints' descent, and a robot near its goal heads for the goal.
    p = to_problem(inst)
    guided = with_fields(stack_problems([inst]), CFG)
    one = jax.tree.map(lambda a: a[0], guided)
    wp = np.asarray(waypoints(p.start, p.goal, one, CFG))
    assert wp[0, 1] > p.start[0, 1] + 0.5 and np.all(wp[0, 2:] == 0)  # up toward the opening
    assert float(robot_cost_to_go(wp, one)[0]) < float(robot_cost_to_go(p.start, one)[0]) - 10 * h + 1e-4
    near = np.asarray(p.goal).copy()
    near[0, 0] -= 0.5
    np.testing.assert_array_equal(np.asarray(waypoints(near, p.goal, one, CFG)), np.asarray(p.goal))


def test_guided_closed_loop_gets_around_the_wall_where_the_plain_one_is_stuck():
    inst = wall_instance()
    res = {}
    for name, g in (("plain", None), ("guided", CFG)):
        cfg = RolloutConfig(max_steps=600, safety=SafetyConfig(), guidance=g)
        res[name] = make_rollout_fn(pd_steer, cfg)(stack_problems([inst]))
    assert not bool(res["plain"].success[0]) and int(res["plain"].reason[0]) == 3  # timeout at the wall
    assert bool(res["guided"].success[0])
    # Guidance only changes the goal input: the rollout needs the problem's fields.
    from ldh_jax.learned.policy import rollout

    with pytest.raises(ValueError, match="with_fields"):
        rollout(pd_steer, to_problem(inst), RolloutConfig(max_steps=10, guidance=CFG))


def test_guided_both_plus_solves_the_wall_at_its_first_iteration_and_validates():
    # The first iteration is the goal rollout from the root: guided, it is the guided closed loop.
    inst = wall_instance()
    steer, dist = analytic_heuristics()
    config = PlannerConfig(capacity=2048)  # the shapes of the command line's run below
    out = {}
    for name, g in (("plain", None), ("guided", CFG)):
        b = bind_variant("BOTH+", config.replace(guidance=g), steer, dist, guidance=g is not None)
        (out[name],) = plan_instances([inst], b.config, seed=0, max_iterations=1, progress=False,
                                      steer_fn=b.steer_fn, distance_fn=b.distance_fn)
    assert not out["plain"].success
    assert out["guided"].success and out["guided"].iterations == 1
    assert validate(inst, out["guided"].solution).valid


def test_guidance_needs_policy_extensions_and_a_sane_grid():
    with pytest.raises(ValueError, match="needs extend_steps"):
        PlannerConfig(guidance=CFG).check()
    with pytest.raises(ValueError, match="cell > 0"):
        GuidanceConfig(cell=0.0)


def test_plan_cli_guides_both_plus_by_default_and_refuses_guidance_without_extensions(tmp_path):
    import json

    from ldh_jax import plan
    from ldh_jax.instances.problem import save_instance

    path = str(tmp_path / "wall.yaml")
    save_instance(wall_instance(), path)
    out = tmp_path / "out"
    args = [path, "--heuristics", "analytic", "--capacity", "2048", "--max-iterations", "1", "--no-progress"]
    assert plan.main([*args, "--variant", "BOTH+", "--out", str(out)]) == 0
    settings = json.loads((out / "settings.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    assert (settings["guidance"], settings["safety"], summary["solved"]) == ("on", "on", 1)
    assert plan.main([*args, "--variant", "BOTH", "--guidance", "on", "--out", str(tmp_path / "x")]) == 2
    # A folder written before the setting existed holds unguided rows: a rerun without guidance resumes it.
    old = tmp_path / "old"
    assert plan.main([*args, "--variant", "NONE", "--out", str(old)]) == 0
    settings = json.loads((old / "settings.json").read_text())
    del settings["guidance"]
    (old / "settings.json").write_text(json.dumps(settings))
    assert plan.main([*args, "--variant", "NONE", "--out", str(old)]) == 0


def test_a_maps_guidance_fields_are_charged_to_its_own_time(monkeypatch):
    """The fields are host work for the map they belong to: made slow on purpose, they show in map_seconds and
    count against the map's time limit (which they here spend before its first iteration)."""
    import time

    from ldh_jax.learned import guidance

    slow = 1.5
    real = guidance.map_fields

    def slow_fields(problem, cfg):
        time.sleep(slow)
        return real(problem, cfg)

    monkeypatch.setattr(guidance, "map_fields", slow_fields)
    inst = wall_instance()
    steer, dist = analytic_heuristics()
    b = bind_variant("BOTH+", PlannerConfig(capacity=2048), steer, dist)
    (res,) = plan_instances([inst], b.config, seed=0, max_iterations=1, progress=False, steer_fn=b.steer_fn,
                            distance_fn=b.distance_fn)
    assert res.success and res.map_seconds >= slow
    (cut,) = plan_instances([inst], b.config, seed=0, time_limit=1.0, progress=False, steer_fn=b.steer_fn,
                            distance_fn=b.distance_fn)
    assert not cut.success and cut.iterations == 0 and cut.reason == "timeout" and cut.map_seconds >= slow
