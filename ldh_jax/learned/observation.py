"""Local observations o^i, shared by the data pipeline, training, rollouts and the planner.

For robot i at joint state x (and a per-robot "goal", which in the planner is x_rand):

* ``goal``: g^i - x^i over position and velocity, the position part clipped to norm r_sense;
* ``neighbors``: x^j - x^i for the nearest robots with ||p^j - p^i|| <= r_sense;
* ``obstacles``: (c - p^i, h) for the nearest boxes (nearest by the distance to the box's
  closest point), where c is the box's centre and h its half-size. The pair describes any
  axis-aligned box exactly: the paper's relative centre for its 1 m cells, and corners and
  extent for boxes of any size (the closest point alone hides where the corners are). With
  ``include_walls``, the four workspace walls count as obstacles of zero size at their
  closest points;
* ``velocity``: the robot's own velocity v^i. In the planner the goal part is x_rand, whose
  velocity is random, so the goal part alone does not tell a head how fast the robot moves;
  the safety layer (:mod:`ldh_jax.learned.safety`) needs it for its braking distances.
* ``robot`` and ``neighbor_robot``: the robot's own (radius, v_max, a_max) and each observed
  neighbour's, from the problem (every robot its own, so mixed teams are seen as they are).
  The safety layer reads them for its clearances and braking; heads read them only where
  their :class:`ldh_jax.learned.models.ModelConfig` says so (``robot_features``).

Sets are padded to ``max_neighbors``/``max_obstacles``, nearest first, with boolean masks.
Everything is pure JAX: jit- and vmap-able over robots and maps.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import jax
import jax.numpy as jnp
from flax import struct

from ldh_jax.exact.dynamics import clip_norm
from ldh_jax.instances.problem import Problem

ELEMENT_DIM = 4  # every set element and the goal part are [dx, dy, dvx, dvy]
ROBOT_DIM = 3  # a robot's own parameters: [radius, v_max, a_max]


@dataclasses.dataclass(frozen=True)
class ObservationConfig:
    r_sense: float = 3.0  # sensing radius [m]
    max_neighbors: int = 6  # padded size of the neighbour set
    max_obstacles: int = 6  # padded size of the obstacle set
    include_walls: bool = True  # workspace walls appear as obstacles


@struct.dataclass
class Observation:
    """Shapes for one robot; batches prepend axes (e.g. [B, N, ...])."""

    goal: jnp.ndarray  # [4]
    neighbors: jnp.ndarray  # [max_neighbors, 4]
    neighbor_mask: jnp.ndarray  # [max_neighbors] bool
    obstacles: jnp.ndarray  # [max_obstacles, 4]: box centre - p^i, half-size [m]
    obstacle_mask: jnp.ndarray  # [max_obstacles] bool
    velocity: jnp.ndarray  # [2] own velocity [m/s]
    # Robot parameters, None in data written before they were observed (train.shards reads them so).
    robot: Optional[jnp.ndarray] = None  # [3] own radius [m], v_max [m/s], a_max [m/s^2]
    neighbor_robot: Optional[jnp.ndarray] = None  # [max_neighbors, 3] each neighbour's, zeros where padded


def _nearest(rel: jnp.ndarray, dist: jnp.ndarray, valid: jnp.ndarray, k: int):
    """Pick the k nearest valid rows of rel [M, 4] by dist [M]; pad when M < k.

    Returns (rows [k, 4], mask [k], indices [k] into the M rows; padded slots index row 0)."""
    m = rel.shape[0]
    if m < k:
        rel = jnp.concatenate([rel, jnp.zeros((k - m, rel.shape[1]), rel.dtype)])
        dist = jnp.concatenate([dist, jnp.full((k - m,), jnp.inf, dist.dtype)])
        valid = jnp.concatenate([valid, jnp.zeros((k - m,), bool)])
    key = jnp.where(valid, dist, jnp.inf)
    _, idx = jax.lax.top_k(-key, k)
    mask = valid[idx]
    return jnp.where(mask[:, None], rel[idx], 0.0), mask, jnp.where(mask, idx, 0)


def robot_parameters(problem: Problem) -> jnp.ndarray:
    """Every robot's (radius, v_max, a_max): [N, 3]."""
    return jnp.stack([problem.radius, problem.max_velocity, problem.max_acceleration], axis=-1)


def goal_part(xi: jnp.ndarray, gi: jnp.ndarray, cfg: ObservationConfig) -> jnp.ndarray:
    """The goal part of one robot's observation: gi - xi [4], position part clipped to r_sense."""
    g = gi - xi
    return jnp.concatenate([clip_norm(g[:2], cfg.r_sense), g[2:]])


def goal_parts(x: jnp.ndarray, goal: jnp.ndarray, cfg: ObservationConfig) -> jnp.ndarray:
    """Every robot's goal part: x, goal [N, 4] -> [N, 4] (what :func:`observe` puts in ``goal``)."""
    return jax.vmap(goal_part, in_axes=(0, 0, None))(x, goal, cfg)


def observe_robot(i, x, goal, problem: Problem, cfg: ObservationConfig) -> Observation:
    """Observation of robot i (int or traced) at joint state x [N, 4] toward goal [N, 4]."""
    xi = x[i]
    pi = xi[:2]
    g = goal_part(xi, goal[i], cfg)

    n = x.shape[0]
    rel = x - xi  # [N, 4]
    d = jnp.linalg.norm(rel[:, :2], axis=-1)
    near = (d <= cfg.r_sense) & (jnp.arange(n) != i)
    neighbors, nmask, nidx = _nearest(rel, d, near, cfg.max_neighbors)

    closest = jnp.clip(pi, problem.box_lo, problem.box_hi)  # [M, 2]
    centre = 0.5 * (problem.box_lo + problem.box_hi)
    half = 0.5 * (problem.box_hi - problem.box_lo)
    valid = problem.box_mask
    if cfg.include_walls:
        lo, hi = problem.workspace_min, problem.workspace_max
        walls = jnp.stack([
            jnp.stack([lo[0], pi[1]]), jnp.stack([hi[0], pi[1]]),
            jnp.stack([pi[0], lo[1]]), jnp.stack([pi[0], hi[1]]),
        ])
        closest = jnp.concatenate([closest, walls])
        centre = jnp.concatenate([centre, walls])
        half = jnp.concatenate([half, jnp.zeros_like(walls)])
        valid = jnp.concatenate([valid, jnp.ones(4, bool)])
    od = jnp.linalg.norm(closest - pi, axis=-1)
    orel = jnp.concatenate([centre - pi, half], axis=-1)
    obstacles, omask, _ = _nearest(orel, od, valid & (od <= cfg.r_sense), cfg.max_obstacles)
    params = robot_parameters(problem).astype(x.dtype)  # [N, 3]
    return Observation(g, neighbors, nmask, obstacles, omask, xi[2:], params[i],
                       jnp.where(nmask[:, None], params[nidx], 0.0))


def observe(x: jnp.ndarray, goal: jnp.ndarray, problem: Problem, cfg: ObservationConfig) -> Observation:
    """Observations of all N robots: x, goal [N, 4] -> Observation with leading [N]."""
    idx = jnp.arange(x.shape[0])
    return jax.vmap(observe_robot, in_axes=(0, None, None, None, None))(idx, x, goal, problem, cfg)
