"""The float64 reference validator against the JAX kernels, against dense sampling, and on every
kind of solution the suite's fixtures produce (file, waypoints, planner, sequential, expert, rollout)."""

import dataclasses
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from ldh_jax.exact import geometry, reference
from ldh_jax.instances.problem import Instance, load_instance
from ldh_jax.instances.solution import RobotTrajectory, Solution, load_solution
from ldh_jax.exact.validator import validate, validate_jax
from planner_cases import easy_instance
from trajectories import follow_waypoints, swap2_waypoints

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

coord = st.floats(-3.0, 3.0, allow_nan=False, width=32)
point = st.tuples(coord, coord).map(lambda p: np.asarray(p, np.float64))


@st.composite
def segment(draw):
    """A segment that is sometimes axis-parallel or a single point (the kernels' special cases)."""
    a = draw(point)
    kind = draw(st.sampled_from(["free", "horizontal", "vertical", "point"]))
    b = draw(point)
    if kind == "horizontal":
        b[1] = a[1]
    elif kind == "vertical":
        b[0] = a[0]
    elif kind == "point":
        b = a.copy()
    return a, b


@st.composite
def box(draw):
    lo = draw(point)
    size = draw(st.tuples(st.floats(0.01, 2.0), st.floats(0.01, 2.0)))
    return lo, lo + np.asarray(size)


def dense_box_distance(a, b, lo, hi, samples=4001):
    s = np.linspace(0.0, 1.0, samples)[:, None]
    q = a + s * (b - a)
    return np.min(np.linalg.norm(np.maximum(np.maximum(lo - q, q - hi), 0.0), axis=-1))


_jax_box = jax.jit(geometry.segment_box_distance)
_jax_pair = jax.jit(geometry.segment_pair_distance)


@SETTINGS
@given(segment(), box())
def test_segment_box_distance_against_dense_sampling_and_the_jax_kernel(seg, bx):
    (a, b), (lo, hi) = seg, bx
    exact = float(reference.segment_box_distance(a, b, lo, hi))
    dense = dense_box_distance(a, b, lo, hi)
    # Exact is a lower bound of the sampled minimum, and within the sampling step of it.
    assert exact <= dense + 1e-12
    assert dense - exact <= np.linalg.norm(b - a) / 4000 + 1e-12
    if exact == 0.0 or dense == 0.0:  # touching: the slab test agrees with the samples
        assert bool(reference.segment_meets_box(a, b, lo, hi)) or dense > 0
    ours = float(_jax_box(*(jnp.asarray(x, jnp.float32) for x in (a, b, lo, hi))))
    assert ours == pytest.approx(exact, abs=2e-5 * (1 + np.abs([a, b, lo, hi]).max()))


@SETTINGS
@given(segment(), segment())
def test_closest_approach_against_dense_sampling_and_the_jax_kernel(seg_a, seg_b):
    (a0, a1), (b0, b1) = seg_a, seg_b
    exact = float(reference.closest_approach(a0, a1, b0, b1))
    s = np.linspace(0.0, 1.0, 4001)[:, None]
    dense = np.min(np.linalg.norm((a0 + s * (a1 - a0)) - (b0 + s * (b1 - b0)), axis=-1))
    assert exact <= dense + 1e-12
    assert dense - exact <= np.linalg.norm((a1 - a0) - (b1 - b0)) / 4000 + 1e-12
    ours = float(_jax_pair(*(jnp.asarray(x, jnp.float32) for x in (a0, a1, b0, b1))))
    assert ours == pytest.approx(exact, abs=2e-5 * (1 + np.abs([a0, a1, b0, b1]).max()))


def test_segment_through_a_box_without_an_end_inside_has_distance_zero():
    lo, hi = np.array([1.0, 1.0]), np.array([2.0, 1.05])
    assert reference.segment_box_distance(np.array([0.0, 0.0]), np.array([3.0, 3.0]), lo, hi) == 0.0
    # On the line x + y = 3.05 + 0.1 sqrt(2): it misses the corner (2, 1.05) by 0.1 m, while both
    # end points are over 0.5 m from the box.
    c = 3.05 + 0.1 * np.sqrt(2)
    d = reference.segment_box_distance(np.array([1.5, c - 1.5]), np.array([2.5, c - 2.5]), lo, hi)
    assert d == pytest.approx(0.1)


# ---------------------------------------------------------------------------------------------
# Whole plans: random Euler plans with random faults, both validators, and dense sampling.

N_BOXES = 3  # fixed, so the JAX validator compiles few shapes
R, VMAX, AMAX = 0.125, 0.5, 0.5


@st.composite
def plan(draw):
    """A random instance and an Euler-consistent plan (sometimes with injected faults).

    Robots share one radius and bounds, so the report's global figures give each check's
    margin. Per-robot duration grids (sequential style, robots parked after their end) and
    shared grids both occur.
    """
    n = draw(st.integers(1, 3))
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    lo = rng.uniform(0.5, 3.0, (N_BOXES, 2))
    hi = lo + rng.uniform(0.05, 0.8, (N_BOXES, 2))
    shared = draw(st.booleans())
    k_shared = int(rng.integers(1, 7))
    dts = rng.uniform(0.2, 1.5, k_shared)
    robots = []
    for _ in range(n):
        k = k_shared if shared else int(rng.integers(0, 7))
        dt = dts if shared else rng.uniform(0.2, 1.5, k)
        x = np.concatenate([rng.uniform(0.2, 3.8, 2), rng.uniform(-0.35, 0.35, 2)])
        u = rng.uniform(-0.45, 0.45, (k, 2))
        states = [x]
        for a, h in zip(u, dt):
            states.append(np.concatenate([states[-1][:2] + states[-1][2:] * h, states[-1][2:] + a * h]))
        robots.append(RobotTrajectory(np.stack(states), u, np.asarray(dt, float)))
    starts = np.stack([r.states[0] for r in robots])
    goals = np.stack([r.states[-1] for r in robots]) + rng.normal(0, draw(st.sampled_from([0.0, 0.3, 1.0])), (n, 4))
    inst = Instance(np.zeros(2), np.full(2, 4.0), lo, hi, starts, goals, ("double_integrator",) * n,
                    np.full(n, R), np.full(n, VMAX), np.full(n, AMAX))
    sol = Solution(tuple(robots), shared, draw(st.sampled_from(["joint", "per_robot"])), draw(st.booleans()))
    sol = dataclasses.replace(sol, cost=sol.computed_cost * draw(st.sampled_from([1.0, 1.0, 2.0])))
    fault = draw(st.sampled_from(["none", "none", "start", "kink"]))
    if fault == "start":
        inst = dataclasses.replace(inst, starts=inst.starts + np.array([0.01, 0, 0, 0]))
    elif fault == "kink" and len(robots[0].actions):
        kinked = robots[0].states.copy()
        kinked[-1, 1] += 0.01
        sol = dataclasses.replace(sol, robots=(dataclasses.replace(robots[0], states=kinked),) + sol.robots[1:])
    return inst, sol


def _margins(inst, sol, ref):
    """Distance of each continuous quantity from its threshold (small: a float32 near-tie)."""
    d2 = np.sum((np.stack([r.states[-1] for r in sol.robots]) - inst.goals) ** 2, axis=-1)
    out = [ref.min_obstacle_clearance, ref.min_wall_clearance, ref.max_speed - VMAX, ref.max_acceleration - AMAX,
           d2.sum() - inst.goal_threshold, np.min(d2 - inst.goal_radius), np.max(d2 - inst.goal_radius)]
    if inst.num_robots > 1:
        out.append(ref.min_pair_distance - 2 * R)
    return np.abs(np.asarray(out))


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(plan())
def test_reference_and_jax_validators_agree_check_by_check(case):
    inst, sol = case
    ref = reference.validate(inst, sol)
    assume(np.all(_margins(inst, sol, ref) > 1e-3))
    jax_rep = validate_jax(inst, sol)
    assert set(jax_rep.failed_checks) == set(ref.failed), (jax_rep.errors, ref.summary())
    both = validate(inst, sol)
    assert both.valid == ref.valid and not both.disagreements


@settings(max_examples=60, deadline=None)
@given(plan())
def test_reference_clearances_against_dense_sampling(case):
    inst, sol = case
    ref = reference.validate(inst, sol)
    # A plan off the Euler model jumps at its nodes; the dense motion below is the Euler one.
    assume(ref.checks["euler"].ok)
    # Sample every robot on a fine time grid with the solution format's motion model.
    times = np.linspace(0.0, sol.makespan, 3001)
    pos = []
    for r in sol.robots:
        t_nodes = np.concatenate([[0.0], np.cumsum(r.durations)])
        p = np.empty((len(times), 2))
        for j, t in enumerate(times):
            if len(r.durations) == 0 or t >= t_nodes[-1]:
                p[j] = r.states[-1, :2]
                continue
            k = int(np.searchsorted(t_nodes, t, side="right") - 1)
            p[j] = r.states[k, :2] + r.states[k, 2:] * (t - t_nodes[k])
        pos.append(p)
    pos = np.stack(pos, axis=1)  # [S, N, 2]
    step = 1.0 * sol.makespan / 3000  # at most 1 m/s relative speed here, so positions move < step
    gap = np.maximum(np.maximum(inst.box_lo[None, None] - pos[:, :, None], pos[:, :, None] - inst.box_hi[None, None]), 0)
    dense_obs = np.linalg.norm(gap, axis=-1).min() - R
    assert ref.min_obstacle_clearance <= dense_obs + 1e-9
    assert dense_obs - ref.min_obstacle_clearance <= step
    wall = np.minimum(pos - inst.workspace_min, inst.workspace_max - pos).min() - R
    assert ref.min_wall_clearance <= wall + 1e-9 and wall - ref.min_wall_clearance <= step
    if inst.num_robots > 1:
        i, j = np.triu_indices(inst.num_robots, 1)
        dense_pair = np.linalg.norm(pos[:, i] - pos[:, j], axis=-1).min()
        assert ref.min_pair_distance <= dense_pair + 1e-9 and dense_pair - ref.min_pair_distance <= 2 * step


# ---------------------------------------------------------------------------------------------
# Every kind of solution the suite's fixtures produce.


def _agree(inst, sol):
    ref = reference.validate(inst, sol)
    rep = validate_jax(inst, sol)
    assert set(rep.failed_checks) == set(ref.failed), (rep.errors, ref.summary())
    assert validate(inst, sol).disagreements == ()
    return ref


def test_agree_on_the_example_and_hand_built_files():
    inst = load_instance(EXAMPLES / "swap2_double_integrator.yaml")
    sol = load_solution(EXAMPLES / "swap2_solution.yaml")
    assert _agree(inst, sol).valid
    assert _agree(inst, follow_waypoints(inst, swap2_waypoints())).valid
    # Faults are rejected by both, on the same check.
    r = sol.robots[0]
    kinked = r.states.copy()
    kinked[10, 0] += 0.05
    assert _agree(inst, dataclasses.replace(sol, robots=(dataclasses.replace(r, states=kinked), sol.robots[1]))).failed == ("euler",)
    assert _agree(inst, dataclasses.replace(sol, cost=sol.computed_cost * 0.5)).failed == ("cost",)
    assert _agree(load_instance(EXAMPLES / "window4_double_integrator.yaml"), sol).failed == ("robot_count",)


def test_agree_on_planner_sequential_expert_and_rollout_solutions(tmp_path):
    from ldh_jax.expert import solve_expert
    from ldh_jax.generate import generate_maps
    from ldh_jax.planner import PlannerConfig, bind_variant, plan_instances
    from ldh_jax.learned.policy import RolloutConfig, rollout_batch
    from ldh_jax.planner import pd_steer
    from ldh_jax.instances.problem import stack_problems
    from ldh_jax.planner.sequential import plan_sequential
    from train.rollout import to_solution

    easy = easy_instance()
    cfg = bind_variant("NONE", PlannerConfig(capacity=2048)).config
    (joint,) = plan_instances([easy], cfg, seed=0, max_iterations=400, progress=False)
    assert joint.success and _agree(easy, joint.solution).valid

    swap = load_instance(EXAMPLES / "swap2_double_integrator.yaml")
    seq = plan_sequential([swap], PlannerConfig(beta_s=0.0, beta_d=0.0, capacity=8192), seed=0,
                          max_iterations=60_000, progress=False)[0]
    assert seq.success and _agree(swap, seq.solution).valid  # per-robot grids, parked robots
    partial = plan_sequential([swap], PlannerConfig(beta_s=0.0, beta_d=0.0, capacity=8192), seed=0,
                              max_iterations=5, progress=False)[0].partial
    assert _agree(swap, partial).valid and not partial.success

    inst = generate_maps(2, 0.1, 1, seed=3)[0]
    res = solve_expert(inst)
    assert res.kept and _agree(inst, res.solution).valid

    rcfg = RolloutConfig(max_steps=60)
    results = rollout_batch(pd_steer, stack_problems([inst]), rcfg)
    sol = to_solution(jax.tree.map(lambda a: a[0], results), rcfg, {})
    _agree(inst, sol)


def test_validate_cli_prints_both_verdicts_and_the_disagreement(tmp_path, capsys, monkeypatch):
    from ldh_jax import validate as validate_mod

    inst_path = EXAMPLES / "swap2_double_integrator.yaml"
    sol_path = EXAMPLES / "swap2_solution.yaml"
    assert validate_mod.main([str(inst_path), str(sol_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("VALID") and out[1].startswith("reference validator (float64 NumPy): VALID")
    # A reference that rejects what the kernels accept: exit 1, and the check is named.
    real = reference.validate

    def strict(inst, sol):
        rep = real(inst, sol)
        return dataclasses.replace(rep, checks={**rep.checks, "pairs": reference.Check(False, "robot 0: too close")})

    monkeypatch.setattr(reference, "validate", strict)
    assert validate_mod.main([str(inst_path), str(sol_path)]) == 1
    out = capsys.readouterr().out
    assert out.startswith("INVALID: robot 0: too close (float64 reference validator)")
    assert "validators disagree on: pairs (jax: accepts, reference: rejects)" in out
