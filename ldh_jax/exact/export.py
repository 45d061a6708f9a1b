"""Solutions on a fixed time step, as db-CBS's tools read them (its checker and visualizer).

db-CBS's tools read a solution as ``result: [{states, actions}, ...]``, one entry per robot, on
its models' fixed step (0.1 s for ``double_integrator_0``), with the same Euler step as this
planner's, and they check that every robot *ends on its own goal* (within about 1 cm and 1 %),
where the planner stops in the joint goal set Σᵢ‖xⁱ − gⁱ‖² ≤ ρN. So an export

1. needs a plan whose every edge lasts exactly ``dt`` (``ldh_jax.plan --export dbcbs`` plans so:
   ApproxSteer's edges last ``dt``, as every policy step does; an Euler edge of another length
   has no exact equivalent in steps of ``dt`` within the bounds);
2. appends a *settle*: from the plan's end every robot is driven home by a PD law (clipped to
   its a_max, its speed kept within v_max), step by step, until each one is within ``tol`` of its
   goal at rest. The settle is no planner, so the whole file is then validated: by both of this
   project's validators (:func:`ldh_jax.exact.validator.validate`, every edge exactly) and
   against db-CBS's end-state tolerance. Softer gains are tried in turn where one settle fails.

The result is an ordinary solution file (``goal_mode: per_robot``, one shared ``durations``
grid of ``dt``), which this project's tools read too; db-CBS's ignore the extra keys.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ldh_jax.exact.reference import clip_norm, euler_step
from ldh_jax.exact.validator import validate
from ldh_jax.instances.problem import Instance
from ldh_jax.instances.solution import RobotTrajectory, Solution

DBCBS_DT = 0.1  # db-CBS's step for double_integrator_0 [s]
SETTLE_TOL = 0.005  # each robot ends this close to its goal, in position [m] and speed [m/s]
# (kp [1/s^2], kd [1/s]) tried in turn: critically damped at 1, 0.7 and 0.5 rad/s.
SETTLE_GAINS = ((1.0, 2.0), (0.5, 1.4), (0.25, 1.0))
SETTLE_STEPS = 1200  # at most 120 s of settling at 0.1 s


class ExportError(ValueError):
    """A solution that cannot be written on the fixed step (the reason is the message)."""


def on_fixed_step(sol: Solution, dt: float) -> bool:
    """Whether every edge of every robot lasts ``dt`` (within float rounding)."""
    return all(np.allclose(r.durations, dt, rtol=0, atol=1e-6) for r in sol.robots)


def _settle(inst: Instance, x: np.ndarray, dt: float, kp: float, kd: float, tol: float, steps: int):
    """PD home from joint state x [N, 4]: (states [K + 1, N, 4], actions [K, N, 2]), or None if it does not arrive."""
    goal = np.asarray(inst.goals, np.float64)
    a_max = np.asarray(inst.max_acceleration, np.float64) * (1 - 1e-6)
    v_max = np.asarray(inst.max_velocity, np.float64) * (1 - 1e-6)
    states, actions = [x], []
    for _ in range(steps):
        err = goal - x
        if np.all(np.linalg.norm(err[:, :2], axis=-1) <= tol) and np.all(np.linalg.norm(x[:, 2:], axis=-1) <= tol):
            return np.stack(states), np.stack(actions).reshape(-1, x.shape[0], 2)
        u = clip_norm(kp * err[:, :2] - kd * x[:, 2:], a_max)
        v1 = clip_norm(x[:, 2:] + u * dt, v_max)  # keep the new speed within v_max
        u = clip_norm((v1 - x[:, 2:]) / dt, a_max)
        x = euler_step(x, u, dt)
        states.append(x)
        actions.append(u)
    return None


def fixed_step(inst: Instance, sol: Solution, dt: float = DBCBS_DT, tol: float = SETTLE_TOL,
               gains=SETTLE_GAINS, steps: int = SETTLE_STEPS) -> Solution:
    """``sol`` (every edge ``dt`` long) followed by a settle that brings every robot to its goal at rest.

    Raises :class:`ExportError` when an edge has another length, or when no settle validates.
    """
    if not on_fixed_step(sol, dt):
        raise ExportError(f"its edges are not all {dt:g} s long (plan with --export dbcbs, whose edges all are)")
    states = np.stack([np.asarray(r.states, np.float64) for r in sol.robots], axis=1)  # [K + 1, N, 4]
    actions = np.stack([np.asarray(r.actions, np.float64) for r in sol.robots], axis=1).reshape(-1, inst.num_robots, 2)
    why = "no settle reached the goals"
    for kp, kd in gains:
        tail = _settle(inst, states[-1], dt, kp, kd, tol, steps)
        if tail is None:
            continue
        xs, us = np.concatenate([states, tail[0][1:]]), np.concatenate([actions, tail[1]])
        robots = tuple(RobotTrajectory(xs[:, i], us[:, i], np.full(len(us), dt)) for i in range(inst.num_robots))
        out = Solution(robots, True, "per_robot", True, None,
                       {**sol.meta, "export": "dbcbs", "dt": dt, "settle_steps": len(tail[1]), "settle_gains": [kp, kd]})
        out = dataclasses.replace(out, cost=out.computed_cost)
        report = validate(inst, out)
        if report.valid:
            return out
        why = f"the settle does not validate ({report.errors[0]})"
    raise ExportError(why)
