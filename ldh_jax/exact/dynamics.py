"""Double-integrator dynamics (the paper's Euler step) and the exact edge check.

Per robot, with state rows ``[x, y, vx, vy]`` and control ``a``:
    p' = p + v * dt,   v' = v + a * dt.
Within an edge the position moves linearly with the *old* velocity, which is what makes
the swept checks in :mod:`ldh_jax.exact.geometry` exact.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ldh_jax.exact import geometry
from ldh_jax.instances.problem import Problem

# Relative slack on the norm bounds, so that a control clipped to exactly a_max (or a
# velocity landing exactly on v_max) is not rejected by float rounding.
BOUND_RTOL = 1e-5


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
    x0: jnp.ndarray, u: jnp.ndarray, dt: jnp.ndarray, problem: Problem, margin: float = 0.0
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Propagate one joint edge and check it exactly.

    Args:
      x0: [N, 4] start states (assumed valid). u: [N, 2] controls. dt: [] duration.
      problem: an unbatched :class:`Problem`. margin: extra clearance in metres.
    Returns:
      x1: [N, 4] end states; ok: [] bool, True when the bounds hold and no disc touches a
      box, a wall or another disc anywhere along the edge.
    """
    x1 = propagate(x0, u, dt)
    acc_ok = jnp.all(jnp.linalg.norm(u, axis=-1) <= problem.max_acceleration * (1 + BOUND_RTOL))
    vel_ok = jnp.all(jnp.linalg.norm(x1[:, 2:], axis=-1) <= problem.max_velocity * (1 + BOUND_RTOL))
    obstacle, pair, wall = geometry.segment_clearances(
        x0[:, :2], x1[:, :2], problem.radius, problem.box_lo, problem.box_hi, problem.box_mask,
        problem.workspace_min, problem.workspace_max,
    )
    clear = (jnp.min(obstacle) >= margin) & (jnp.min(pair) >= margin) & (jnp.min(wall) >= margin)
    ok = acc_ok & vel_ok & clear & (dt > 0)
    return x1, ok


def goal_distance_sq(x: jnp.ndarray, goal: jnp.ndarray) -> jnp.ndarray:
    """Per-robot squared distance to goal over position and velocity: [N, 4] x2 -> [N]."""
    return jnp.sum((x - goal) ** 2, axis=-1)


def in_goal(x: jnp.ndarray, problem: Problem) -> jnp.ndarray:
    """Joint goal set: sum_i ||x^i - g^i||^2 <= goal_threshold."""
    return jnp.sum(goal_distance_sq(x, problem.goal)) <= problem.goal_threshold
