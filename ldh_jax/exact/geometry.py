"""Exact continuous collision geometry for discs moving on straight segments.

Under the Euler model a robot's position is linear in time within an edge
(p(s) = p0 + s * (p1 - p0), s in [0, 1]), so every check here is exact along the
whole edge, not only at its end points:

* disc vs. axis-aligned box: the minimum distance from the segment to the box;
* disc vs. disc: the closest approach of the two robots' relative linear motion;
* disc vs. workspace walls: the constraint is convex, so the end points decide.

Kernels are written for one segment (one robot, one box) and vmapped; they refuse
nothing but are only meaningful on the shapes in their docstrings. The same kernels
serve the jitted planner and the validator, so both give the same verdicts.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def point_box_distance(p: jnp.ndarray, lo: jnp.ndarray, hi: jnp.ndarray) -> jnp.ndarray:
    """Euclidean distance from point ``p`` [2] to box [lo, hi] ([2] each); 0 inside."""
    d = jnp.maximum(jnp.maximum(lo - p, p - hi), 0.0)
    return jnp.sqrt(jnp.sum(d * d))


# An optimal 12-comparator sorting network for 6 values: the same result as jnp.sort,
# but plain min/max ops, which vectorize under vmap (XLA's sort does not; it was a
# quarter of the planner's step time on CPU).
_SORT6 = ((1, 2), (0, 2), (0, 1), (4, 5), (3, 5), (3, 4), (0, 3), (1, 4), (2, 5), (2, 4), (1, 3), (2, 3))


def _sort6(x: jnp.ndarray) -> jnp.ndarray:
    v = [x[i] for i in range(6)]
    for i, j in _SORT6:
        v[i], v[j] = jnp.minimum(v[i], v[j]), jnp.maximum(v[i], v[j])
    return jnp.stack(v)


def segment_box_distance(p0: jnp.ndarray, p1: jnp.ndarray, lo: jnp.ndarray, hi: jnp.ndarray) -> jnp.ndarray:
    """Exact minimum distance from segment p0->p1 ([2] each) to box [lo, hi].

    The squared distance to a box is convex and piecewise quadratic in the segment
    parameter s, with breakpoints where the segment crosses the box's slab lines. On
    each piece the active faces are fixed, so its minimiser is closed-form; the global
    minimum is the least of the pieces' minima.
    """
    d = p1 - p0
    safe = jnp.where(d == 0.0, 1.0, d)
    cross = jnp.concatenate([(lo - p0) / safe, (hi - p0) / safe])  # [4]
    cross = jnp.where(jnp.concatenate([d, d]) == 0.0, 0.0, cross)
    cand = _sort6(jnp.clip(jnp.concatenate([jnp.array([0.0, 1.0], p0.dtype), cross]), 0.0, 1.0))  # [6]
    a, b = cand[:-1], cand[1:]  # [5] pieces
    mid = 0.5 * (a + b)
    q = p0[None, :] + mid[:, None] * d[None, :]  # [5, 2]
    below, above = q < lo, q > hi
    active = below | above
    bound = jnp.where(below, lo, hi)
    num = jnp.sum(jnp.where(active, d * (bound - p0), 0.0), axis=-1)
    den = jnp.sum(jnp.where(active, d * d, 0.0), axis=-1)
    s_star = jnp.where(den > 0, num / jnp.where(den > 0, den, 1.0), mid)
    s_star = jnp.clip(s_star, a, b)
    s_all = jnp.concatenate([s_star, jnp.array([0.0, 1.0], p0.dtype)])
    pts = p0[None, :] + s_all[:, None] * d[None, :]
    return jnp.min(jax.vmap(point_box_distance, in_axes=(0, None, None))(pts, lo, hi))


def segment_pair_distance(a0: jnp.ndarray, a1: jnp.ndarray, b0: jnp.ndarray, b1: jnp.ndarray) -> jnp.ndarray:
    """Closest approach of two points moving linearly over the same interval ([2] each)."""
    q0 = a0 - b0
    w = (a1 - a0) - (b1 - b0)
    ww = jnp.sum(w * w)
    s = jnp.where(ww > 0, jnp.clip(-jnp.sum(q0 * w) / jnp.where(ww > 0, ww, 1.0), 0.0, 1.0), 0.0)
    q = q0 + s * w
    return jnp.sqrt(jnp.sum(q * q))


def box_clearance(p0, p1, radius, box_lo, box_hi, box_mask):
    """[N] min over real boxes of (segment distance - radius); +inf with no boxes. p0, p1: [N, 2]."""
    box_d = jax.vmap(jax.vmap(segment_box_distance, in_axes=(None, None, 0, 0)), in_axes=(0, 0, None, None))(
        p0, p1, box_lo, box_hi
    )  # [N, M]
    box_d = jnp.where(box_mask[None, :], box_d, jnp.inf)
    return jnp.min(box_d, axis=-1) - radius


def pair_clearance(p0, p1, radius):
    """[N, N] (closest approach - r_i - r_j) of the discs' relative linear motion, +inf on the diagonal."""
    n = p0.shape[0]
    pair_d = jax.vmap(jax.vmap(segment_pair_distance, in_axes=(None, None, 0, 0)), in_axes=(0, 0, None, None))(
        p0, p1, p0, p1
    )  # [N, N]
    pair = pair_d - (radius[:, None] + radius[None, :])
    return jnp.where(jnp.eye(n, dtype=bool), jnp.inf, pair)


def wall_clearance(p0, p1, radius, workspace_min, workspace_max):
    """[N] min distance margin of the disc to the workspace boundary (convex: the end points decide)."""
    ends = jnp.stack([p0, p1])  # [2, N, 2]
    return jnp.minimum(
        jnp.min(ends - workspace_min, axis=(0, 2)), jnp.min(workspace_max - ends, axis=(0, 2))
    ) - radius


def segment_clearances(p0, p1, radius, box_lo, box_hi, box_mask, workspace_min, workspace_max):
    """Signed clearances of N discs moving p0 -> p1 over one common interval.

    Args:
      p0, p1: [N, 2] positions at the start and end of the interval.
      radius: [N]. box_lo, box_hi: [M, 2]; box_mask: [M]. workspace_min/max: [2].
    Returns:
      obstacle: [N] min over real boxes of (distance - radius); +inf with no boxes.
      pair: [N, N] (closest approach - r_i - r_j), +inf on the diagonal.
      wall: [N] min distance margin of the disc to the workspace boundary.
    A negative value is a collision; the check is exact along the segment.
    """
    return (box_clearance(p0, p1, radius, box_lo, box_hi, box_mask), pair_clearance(p0, p1, radius),
            wall_clearance(p0, p1, radius, workspace_min, workspace_max))


def nearest_boxes(p0, p1, box_lo, box_hi, box_mask, k: int):
    """The least segment distance over the ``k`` boxes nearest each start point, and a bound on the others.

    p0, p1: [N, 2]; boxes [M, 2] with M > k. Returns (near [N], rest [N]): ``near`` is the exact
    :func:`segment_box_distance` minimised over the k real boxes of least bound (+inf where there are
    none), ``rest`` the least bound of the boxes left out. The bound of a box is its distance from p0
    less the segment's length (the distance along a segment is 1-Lipschitz), so every box left out is
    at least ``rest`` from the segment: where ``rest`` clears a robot, ``near`` decides it exactly.
    The picks are k passes of a min over the boxes (XLA's sort does not vectorize under vmap).
    """
    length = jnp.linalg.norm(p1 - p0, axis=-1)  # [N]
    start_d = jax.vmap(jax.vmap(point_box_distance, in_axes=(None, 0, 0)), in_axes=(0, None, None))(p0, box_lo, box_hi)
    bound = jnp.where(box_mask[None], start_d - length[:, None], jnp.inf)  # [N, M]
    cols = jnp.arange(box_lo.shape[0])[None]
    picks = []
    for _ in range(k):
        j = jnp.argmin(bound, axis=1)  # [N]
        picks.append(j)
        bound = jnp.where(cols == j[:, None], jnp.inf, bound)
    idx = jnp.stack(picks, axis=1)  # [N, k]
    d = jax.vmap(jax.vmap(segment_box_distance, in_axes=(None, None, 0, 0)))(p0, p1, box_lo[idx], box_hi[idx])
    return jnp.min(jnp.where(box_mask[idx], d, jnp.inf), axis=1), jnp.min(bound, axis=1)
