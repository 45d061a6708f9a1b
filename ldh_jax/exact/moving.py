"""Time-parameterised moving obstacles: other robots' planned trajectories, checked exactly.

A trajectory is stored as node times ``times`` [K+1] and node positions ``pos`` [K+1, 2];
between nodes the position is linear (the Euler model), and after the last node the robot
stays parked there. Padded trajectories repeat their last node (zero-length segments).

For an edge of the planning robot over [t0, t0 + dt], every obstacle segment overlapping
that interval is checked with the exact closest approach of two linear motions over the
overlap, so nothing can pass through anything between nodes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from ldh_jax.exact import geometry

PARKED_UNTIL = 1e9  # seconds: the parked tail is a segment that lasts "forever"


@struct.dataclass
class MovingObstacles:
    times: jnp.ndarray  # [R, K+1] node times, non-decreasing, times[:, 0] = 0
    pos: jnp.ndarray  # [R, K+1, 2]
    radius: jnp.ndarray  # [R]
    mask: jnp.ndarray  # [R] bool, False for padding rows


def from_trajectories(trajs, radius, max_nodes: int | None = None) -> MovingObstacles:
    """Pack host trajectories (objects with ``states`` [K+1, 4] and ``durations`` [K]).

    ``max_nodes`` pads every trajectory to the same node count (static shapes); with no
    trajectory at all one masked dummy row is returned.
    """
    rows = [(np.concatenate([[0.0], np.cumsum(t.durations)]), np.asarray(t.states)[:, :2]) for t in trajs]
    k = max_nodes or max([len(r[0]) for r in rows] + [1])
    times = np.zeros((max(1, len(rows)), k))
    pos = np.zeros((max(1, len(rows)), k, 2))
    for i, (t, p) in enumerate(rows):
        if len(t) > k:
            raise ValueError(f"trajectory {i} has {len(t)} nodes > max_nodes={k}")
        times[i, : len(t)], times[i, len(t):] = t, t[-1]
        pos[i, : len(t)], pos[i, len(t):] = p, p[-1]
    mask = np.zeros(max(1, len(rows)), bool)
    mask[: len(rows)] = True
    rad = np.zeros(max(1, len(rows)))
    rad[: len(rows)] = np.asarray(radius, float)[: len(rows)] if len(rows) else 0.0
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    return MovingObstacles(f32(times), f32(pos), f32(rad), jnp.asarray(mask))


def _one_obstacle_distance(p0, v, t0, t1, times, pos):
    """Least distance between the robot moving p0 + v (t - t0) on [t0, t1] and one trajectory."""
    seg_t0 = times
    seg_t1 = jnp.concatenate([times[1:], jnp.array([PARKED_UNTIL], times.dtype)])
    seg_p0 = pos
    seg_p1 = jnp.concatenate([pos[1:], pos[-1:]], axis=0)
    a = jnp.maximum(t0, seg_t0)
    b = jnp.minimum(t1, seg_t1)
    overlap = b >= a
    span = jnp.maximum(seg_t1 - seg_t0, 1e-12)

    def at(t, k_t0, k_p0, k_p1, k_span):
        w = jnp.clip((t - k_t0) / k_span, 0.0, 1.0)
        return k_p0 + w * (k_p1 - k_p0)

    oa = jax.vmap(at)(a, seg_t0, seg_p0, seg_p1, span)  # [K+1, 2]
    ob = jax.vmap(at)(b, seg_t0, seg_p0, seg_p1, span)
    ra = p0 + v * (a - t0)[:, None]
    rb = p0 + v * (b - t0)[:, None]
    d = jax.vmap(geometry.segment_pair_distance)(ra, rb, oa, ob)
    return jnp.min(jnp.where(overlap, d, jnp.inf))


def moving_clearance(p0: jnp.ndarray, v: jnp.ndarray, t0: jnp.ndarray, dt: jnp.ndarray, radius: jnp.ndarray,
                     obstacles: MovingObstacles) -> jnp.ndarray:
    """Least gap (distance - r - r_j) between one robot's edge and all moving obstacles.

    p0, v: [2] (the edge moves p0 + v * s for s in [0, dt]); t0, dt, radius: [].
    Returns +inf when there is no real obstacle.
    """
    d = jax.vmap(_one_obstacle_distance, in_axes=(None, None, None, None, 0, 0))(
        p0, v, t0, t0 + dt, obstacles.times, obstacles.pos
    )
    gap = d - radius - obstacles.radius
    return jnp.min(jnp.where(obstacles.mask, gap, jnp.inf))
