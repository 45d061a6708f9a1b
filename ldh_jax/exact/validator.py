"""Solution validator: exact checks of a solution file against its instance, done twice.

The command is ``python -m ldh_jax.validate`` (:mod:`ldh_jax.validate`).

Checks, in order: robot count and start match, dynamics consistency (each state is the
Euler step of the previous one), acceleration and speed bounds, the swept obstacle, wall
and robot-robot checks along every edge (exact; see :mod:`ldh_jax.exact.geometry`), the goal
set, and the reported cost.

:func:`validate` runs these checks with the planner's jitted float32 kernels
(:func:`validate_jax`) and again with the independent float64 NumPy reference
(:mod:`ldh_jax.exact.reference`). A plan is valid only when both accept it; when their per-check
verdicts differ, the report names the checks (:attr:`Report.disagreements`).
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from ldh_jax.exact import geometry, reference
from ldh_jax.exact.dynamics import BOUND_RTOL, propagate
from ldh_jax.instances.problem import Instance, load_instance, to_problem
from ldh_jax.instances.solution import Solution, load_solution, positions_at

START_TOL = 1e-4  # m (and m/s): start states must match the instance
DYNAMICS_TOL = 1e-4  # states must follow the Euler model to this absolute tolerance
COST_RTOL = 1e-3  # reported cost vs. recomputed
GOAL_ATOL = 1e-6


@dataclasses.dataclass
class Report:
    valid: bool
    errors: list[str]
    success_flag: bool
    cost: float
    min_pair_distance: float  # closest approach of two robot centres [m]
    min_obstacle_clearance: float  # least disc-to-box gap [m]
    max_speed: float
    max_acceleration: float
    duration: float
    failed_checks: tuple[str, ...] = ()  # names (ldh_jax.exact.reference.CHECKS) the JAX checks rejected
    reference: reference.ReferenceReport | None = None  # the float64 reference's verdicts (None: not run)

    @property
    def disagreements(self) -> tuple[str, ...]:
        """Checks on which the JAX and the reference validator give different verdicts."""
        if self.reference is None:
            return ()
        ref = self.reference.failed
        return tuple(c for c in reference.CHECKS if c in self.reference.checks and (c in self.failed_checks) != (c in ref))

    def disagreement_text(self) -> str:
        return ", ".join(f"{c} (jax: {'rejects' if c in self.failed_checks else 'accepts'}, reference: "
                         f"{'rejects' if c in self.reference.failed else 'accepts'})" for c in self.disagreements)

    def summary(self) -> str:
        figs = (
            f"cost={self.cost:.4f} duration={self.duration:.3f}s min_pair_distance={self.min_pair_distance:.4f}m "
            f"min_obstacle_clearance={self.min_obstacle_clearance:.4f}m max_speed={self.max_speed:.4f} "
            f"max_acceleration={self.max_acceleration:.4f}"
        )
        if not self.valid:
            return f"INVALID: {self.errors[0]} ({len(self.errors)} problem(s)); {figs}"
        if not self.success_flag:
            return f"PARTIAL: trajectory marked success: false, not counted as a solution; {figs}"
        return f"VALID: {figs}"


@jax.jit
def _interval_clearances(p0, p1, radius, box_lo, box_hi, box_mask, wmin, wmax):
    f = lambda a, b: geometry.segment_clearances(a, b, radius, box_lo, box_hi, box_mask, wmin, wmax)  # noqa: E731
    return jax.vmap(f)(p0, p1)


def validate(inst: Instance, sol: Solution, max_errors: int = 20) -> Report:
    """Both validators; valid when both accept. Reference-only rejections join ``errors``."""
    rep = validate_jax(inst, sol, max_errors)
    ref = reference.validate(inst, sol)
    errors = list(rep.errors)
    for name in ref.failed:
        if name not in rep.failed_checks and len(errors) < max_errors:
            errors.append(f"{ref.checks[name].detail} (float64 reference validator)")
    return dataclasses.replace(rep, valid=rep.valid and ref.valid, errors=errors, reference=ref)


def validate_jax(inst: Instance, sol: Solution, max_errors: int = 20) -> Report:
    """The checks with the planner's float32 JAX kernels alone."""
    errors: list[str] = []
    failed: list[str] = []
    n = inst.num_robots

    def err(check, msg):
        if check not in failed:
            failed.append(check)
        if len(errors) < max_errors:
            errors.append(msg)

    if len(sol.robots) != n:
        return Report(False, [f"solution has {len(sol.robots)} robots, instance has {n}"], sol.success,
                      sol.computed_cost, np.nan, np.nan, np.nan, np.nan, np.nan, ("robot_count",))

    max_speed = max_acc = 0.0
    for i, r in enumerate(sol.robots):
        if np.max(np.abs(r.states[0] - inst.starts[i])) > START_TOL:
            err("start", f"robot {i}: start {r.states[0].tolist()} does not match the instance start {inst.starts[i].tolist()}")
        if len(r.actions):
            pred = propagate(r.states[:-1], r.actions, r.durations[:, None])  # numpy, in the file's precision
            gap = np.max(np.abs(pred - r.states[1:]), axis=1)
            bad = np.nonzero(gap > DYNAMICS_TOL)[0]
            if bad.size:
                err("euler", f"robot {i}, edge {bad[0]}: state does not follow the Euler model (off by {gap[bad[0]]:.3g})")
            acc = np.linalg.norm(r.actions, axis=1)
            max_acc = max(max_acc, float(acc.max()))
            bad = np.nonzero(acc > inst.max_acceleration[i] * (1 + BOUND_RTOL))[0]
            if bad.size:
                err("acceleration", f"robot {i}, edge {bad[0]}: acceleration {acc[bad[0]]:.4f} exceeds {inst.max_acceleration[i]:g}")
        speed = np.linalg.norm(r.states[:, 2:], axis=1)
        max_speed = max(max_speed, float(speed.max()))
        bad = np.nonzero(speed > inst.max_velocity[i] * (1 + BOUND_RTOL))[0]
        if bad.size:
            err("speed", f"robot {i}, state {bad[0]}: speed {speed[bad[0]]:.4f} exceeds {inst.max_velocity[i]:g}")

    # Swept checks on the union of all robots' time grids: within each interval every robot
    # moves linearly (or is parked), so the segment checks are exact.
    grid = np.unique(np.concatenate([np.concatenate([[0.0], np.cumsum(r.durations)]) for r in sol.robots]))
    min_pair = min_obs = np.inf
    times = grid if len(grid) >= 2 else np.array([0.0, 0.0])
    pos, edge = zip(*(positions_at(r, times) for r in sol.robots))
    pos = np.stack(pos, axis=1)  # [T, N, 2]
    edge = np.stack(edge, axis=1)  # [T, N]
    prob = to_problem(inst)
    # Pad the interval count to a power of two (repeating the last, already checked
    # interval) so validating many files compiles only a few shapes.
    k = len(times) - 1
    idx = np.minimum(np.arange(1 << max(0, (k - 1).bit_length())), k - 1)
    obstacle, pair, wall = (np.asarray(a)[:k] for a in _interval_clearances(
        np.asarray(pos[:-1][idx], np.float32), np.asarray(pos[1:][idx], np.float32), prob.radius,
        prob.box_lo, prob.box_hi, prob.box_mask, prob.workspace_min, prob.workspace_max,
    ))
    if inst.num_obstacles:
        min_obs = float(obstacle.min())
    rr = inst.radius[:, None] + inst.radius[None, :]
    if n > 1:
        min_pair = float(np.min(pair + rr))
    for check, name, arr in (("obstacles", "an obstacle box", obstacle), ("workspace", "the workspace boundary", wall)):
        hit = np.argwhere(arr < 0)
        if hit.size:
            t, i = hit[0]
            err(check, f"robot {i}, edge {edge[t, i]}: disc hits {name} (clearance {arr[t, i]:.4f} m)"
                f" between t={times[t]:.3f}s and t={times[t + 1]:.3f}s")
    hit = np.argwhere(pair < 0)
    if hit.size:
        t, i, j = hit[0]
        err("pairs", f"robot {i}, edge {edge[t, i]}: collides with robot {j} (gap {pair[t, i, j]:.4f} m)"
            f" between t={times[t]:.3f}s and t={times[t + 1]:.3f}s")

    finals = np.stack([r.states[-1] for r in sol.robots])
    d2 = np.sum((finals - inst.goals) ** 2, axis=1)
    if sol.goal_mode == "per_robot":
        bad = np.nonzero(d2 > inst.goal_radius + GOAL_ATOL)[0]
        if bad.size and sol.success:
            err("goal", f"robot {bad[0]}: final state misses its goal (||x-g||^2 = {d2[bad[0]]:.4f} > {inst.goal_radius:g})")
    elif d2.sum() > inst.goal_threshold + GOAL_ATOL and sol.success:
        err("goal", f"final joint state misses the goal set (sum ||x-g||^2 = {d2.sum():.4f} > {inst.goal_threshold:g})")

    cost = sol.computed_cost
    if sol.cost is not None and abs(sol.cost - cost) > COST_RTOL * max(1.0, abs(cost)):
        err("cost", f"reported cost {sol.cost:.6g} differs from the recomputed {cost:.6g}")

    return Report(not errors, errors, sol.success, cost, min_pair, min_obs, max_speed, max_acc, sol.makespan,
                  tuple(failed))


def validate_files(instance_path: str, solution_path: str) -> Report:
    return validate(load_instance(instance_path), load_solution(solution_path))
