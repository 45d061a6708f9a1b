"""Double-integrator dynamics (the paper's Euler step) and the exact edge check.

Per robot, with state rows ``[x, y, vx, vy]`` and control ``a``:
    p' = p + v * dt,   v' = v + a * dt.
Within an edge the position moves linearly with the *old* velocity, which is what makes
the swept checks in :mod:`ldh_jax.exact.geometry` exact.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ldh_jax.core.lazy import only_if
from ldh_jax.exact import geometry
from ldh_jax.instances.problem import Problem

# Relative slack on the norm bounds, so that a control clipped to exactly a_max (or a
# velocity landing exactly on v_max) is not rejected by float rounding.
BOUND_RTOL = 1e-5
# Boxes measured exactly per robot in a closed-loop step's check (edge_check's ``screen``): a step is
# at most v_max * 0.1 s long, and no point of a map of disjoint cells comes within half a cell of more
# than four of them, so the others are cleared by their bound and never measured.
STEP_SCREEN = 4


def propagate(x: jnp.ndarray, u: jnp.ndarray, dt: jnp.ndarray) -> jnp.ndarray:
    """Euler step for N robots: x [N, 4], u [N, 2], dt [] seconds -> [N, 4].

    A numpy ``x`` gives a numpy result in its precision (host checks such as the validator's,
    with nothing to compile); arrays and tracers give a JAX one.
    """
    xp = np if isinstance(x, np.ndarray) else jnp
    p, v = x[..., :2], x[..., 2:]
    return xp.concatenate([p + v * dt, v + u * dt], axis=-1)


def clip_norm(u: jnp.ndarray, bound: jnp.ndarray) -> jnp.ndarray:
    """Scale rows of u [N, 2] so that ||u_i|| <= bound_i ([N])."""
    n = jnp.linalg.norm(u, axis=-1)
    scale = jnp.minimum(1.0, bound / jnp.maximum(n, 1e-12))
    return u * scale[..., None]


def edge_check(
    x0: jnp.ndarray, u: jnp.ndarray, dt: jnp.ndarray, problem: Problem, margin: float = 0.0, screen: int = 0
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Propagate one joint edge and check it exactly.

    Args:
      x0: [N, 4] start states (assumed valid). u: [N, 2] controls. dt: [] duration.
      problem: an unbatched :class:`Problem`. margin: extra clearance in metres.
      screen: 0 measures every box; k > 0 measures the k boxes nearest each robot
        (:func:`ldh_jax.exact.geometry.nearest_boxes`) and all of them only where the others'
        bound does not clear a robot that the k clear (a one-trip loop, skipped when no robot
        needs it, under vmap too). The verdict is the same; short edges (a closed-loop step)
        rarely need the full measure, long ones often do.
    Returns:
      x1: [N, 4] end states; ok: [] bool, True when the bounds hold and no disc touches a
      box, a wall or another disc anywhere along the edge.
    """
    x1 = propagate(x0, u, dt)
    acc_ok = jnp.all(jnp.linalg.norm(u, axis=-1) <= problem.max_acceleration * (1 + BOUND_RTOL))
    vel_ok = jnp.all(jnp.linalg.norm(x1[:, 2:], axis=-1) <= problem.max_velocity * (1 + BOUND_RTOL))
    p0, p1 = x0[:, :2], x1[:, :2]
    pair = geometry.pair_clearance(p0, p1, problem.radius)
    wall = geometry.wall_clearance(p0, p1, problem.radius, problem.workspace_min, problem.workspace_max)
    clear = (jnp.min(pair) >= margin) & (jnp.min(wall) >= margin) & _boxes_clear(p0, p1, problem, margin, screen)
    ok = acc_ok & vel_ok & clear & (dt > 0)
    return x1, ok


def _boxes_clear(p0, p1, problem: Problem, margin: float, screen: int) -> jnp.ndarray:
    """[] bool: every robot's segment clears every real box by ``margin``; see edge_check's ``screen``."""
    operands = (p0, p1, problem.radius, problem.box_lo, problem.box_hi, problem.box_mask)
    full = lambda *ops: jnp.min(geometry.box_clearance(*ops)) >= margin  # noqa: E731
    if screen <= 0 or screen >= problem.box_lo.shape[0]:
        return full(*operands)
    near, rest = geometry.nearest_boxes(p0, p1, problem.box_lo, problem.box_hi, problem.box_mask, screen)
    near_ok = jnp.all(near - problem.radius >= margin)
    unsure = near_ok & jnp.any(rest - problem.radius < margin)  # boxes left out may touch a robot
    return near_ok & jnp.where(unsure, only_if(unsure, full, *operands), True)


def goal_distance_sq(x: jnp.ndarray, goal: jnp.ndarray) -> jnp.ndarray:
    """Per-robot squared distance to goal over position and velocity: [N, 4] x2 -> [N]."""
    return jnp.sum((x - goal) ** 2, axis=-1)


def in_goal(x: jnp.ndarray, problem: Problem) -> jnp.ndarray:
    """Joint goal set: sum_i ||x^i - g^i||^2 <= goal_threshold."""
    return jnp.sum(goal_distance_sq(x, problem.goal)) <= problem.goal_threshold
