"""Exact continuous collision geometry for discs moving on straight segments.

Under the Euler model a robot's position is linear in time within an edge
(p(s) = p0 + s * (p1 - p0), s in [0, 1]), so every check here is exact along the
whole edge, not only at its end points:

* disc vs. axis-aligned box: the minimum distance from the segment to the box;
* disc vs. disc: the closest approach of the two robots' relative linear motion;
* disc vs. workspace walls: the constraint is convex, so the end points decide.

Kernels take points as [..., 2] arrays whose leading axes broadcast (one segment, or every robot
against every box or robot at once); they refuse nothing but are only meaningful on the shapes in
their docstrings. The same kernels serve the jitted planner and the validator, so both give the
same verdicts.
"""

from __future__ import annotations

import jax.numpy as jnp


def point_box_distance(p: jnp.ndarray, lo: jnp.ndarray, hi: jnp.ndarray) -> jnp.ndarray:
    """Euclidean distance from point ``p`` [..., 2] to box [lo, hi] ([..., 2] each, leading axes broadcast); 0
    inside."""
    return _point_box_xy(p[..., 0], p[..., 1], lo[..., 0], lo[..., 1], hi[..., 0], hi[..., 1])


# The kernels below are written on each coordinate separately (x and y arrays of any common shape), so that
# a matrix of them ([N, M] robots by boxes, [N, N] pairs) is one fused, vectorized loop. Written as vmaps of
# [2]-vector kernels, their sums over a minor axis of 2 ran more than ten times slower at 64 and 128 robots.
# XLA may fuse a product and a sum into one rounding (FMA), so a value can differ in its last bit from the
# same formula evaluated op by op; the checks keep ``edge_margin`` of clearance for that (and the float64
# reference validator, ldh_jax.exact.reference, checks every written plan independently).


def _point_box_xy(px, py, lox, loy, hix, hiy):
    dx = jnp.maximum(jnp.maximum(lox - px, px - hix), 0.0)
    dy = jnp.maximum(jnp.maximum(loy - py, py - hiy), 0.0)
    return jnp.sqrt(dx * dx + dy * dy)


# An optimal 12-comparator sorting network for 6 values: the same result as jnp.sort,
# but plain min/max ops, which vectorize under vmap (XLA's sort does not; it was a
# quarter of the planner's step time on CPU).
_SORT6 = ((1, 2), (0, 2), (0, 1), (4, 5), (3, 5), (3, 4), (0, 3), (1, 4), (2, 5), (2, 4), (1, 3), (2, 3))


def _sort6(v: list) -> list:
    v = list(v)
    for i, j in _SORT6:
        v[i], v[j] = jnp.minimum(v[i], v[j]), jnp.maximum(v[i], v[j])
    return v


def segment_box_distance(p0: jnp.ndarray, p1: jnp.ndarray, lo: jnp.ndarray, hi: jnp.ndarray) -> jnp.ndarray:
    """Exact minimum distance from segment p0->p1 to box [lo, hi] ([..., 2] each, leading axes broadcast).

    The squared distance to a box is convex and piecewise quadratic in the segment
    parameter s, with breakpoints where the segment crosses the box's slab lines. On
    each piece the active faces are fixed, so its minimiser is closed-form; the global
    minimum is the least of the pieces' minima.
    """
    return _segment_box_xy(p0[..., 0], p0[..., 1], p1[..., 0], p1[..., 1], lo[..., 0], lo[..., 1], hi[..., 0],
                           hi[..., 1])


def _segment_box_xy(p0x, p0y, p1x, p1y, lox, loy, hix, hiy):
    """:func:`segment_box_distance` on coordinates (arrays of any shapes that broadcast)."""
    dx, dy = p1x - p0x, p1y - p0y
    zx, zy = dx == 0.0, dy == 0.0
    sx, sy = jnp.where(zx, 1.0, dx), jnp.where(zy, 1.0, dy)
    cross = [jnp.where(zx, 0.0, (lox - p0x) / sx), jnp.where(zy, 0.0, (loy - p0y) / sy),
             jnp.where(zx, 0.0, (hix - p0x) / sx), jnp.where(zy, 0.0, (hiy - p0y) / sy)]
    zero = jnp.zeros_like(cross[0])
    cand = _sort6([zero, zero + 1.0] + [jnp.clip(c, 0.0, 1.0) for c in cross])
    best = None
    for a, b in zip(cand[:-1], cand[1:]):  # the 5 pieces
        mid = 0.5 * (a + b)
        qx, qy = p0x + mid * dx, p0y + mid * dy
        below_x, above_x, below_y, above_y = qx < lox, qx > hix, qy < loy, qy > hiy
        act_x, act_y = below_x | above_x, below_y | above_y
        num = jnp.where(act_x, dx * (jnp.where(below_x, lox, hix) - p0x), 0.0) + jnp.where(
            act_y, dy * (jnp.where(below_y, loy, hiy) - p0y), 0.0)
        den = jnp.where(act_x, dx * dx, 0.0) + jnp.where(act_y, dy * dy, 0.0)
        s = jnp.clip(jnp.where(den > 0, num / jnp.where(den > 0, den, 1.0), mid), a, b)
        d = _point_box_xy(p0x + s * dx, p0y + s * dy, lox, loy, hix, hiy)
        best = d if best is None else jnp.minimum(best, d)
    # and the end points, at s = 0 and 1 as the pieces' points are (p0 + s d)
    ends = jnp.minimum(_point_box_xy(p0x, p0y, lox, loy, hix, hiy),
                       _point_box_xy(p0x + dx, p0y + dy, lox, loy, hix, hiy))
    return jnp.minimum(best, ends)


def segment_pair_distance(a0: jnp.ndarray, a1: jnp.ndarray, b0: jnp.ndarray, b1: jnp.ndarray) -> jnp.ndarray:
    """Closest approach of two points moving linearly over the same interval ([..., 2] each)."""
    q, w = a0 - b0, (a1 - a0) - (b1 - b0)
    return _pair_xy(q[..., 0], q[..., 1], w[..., 0], w[..., 1])


def _pair_xy(qx, qy, wx, wy):
    """Least norm of (q + s w) over s in [0, 1], on coordinates (q: the start offset, w: the relative motion)."""
    ww = wx * wx + wy * wy
    moving = ww > 0
    s = jnp.where(moving, jnp.clip(-(qx * wx + qy * wy) / jnp.where(moving, ww, 1.0), 0.0, 1.0), 0.0)
    ex, ey = qx + s * wx, qy + s * wy
    return jnp.sqrt(ex * ex + ey * ey)


def box_clearance(p0, p1, radius, box_lo, box_hi, box_mask):
    """[N] min over real boxes of (segment distance - radius); +inf with no boxes. p0, p1: [N, 2]."""
    box_d = segment_box_distance(p0[:, None], p1[:, None], box_lo[None], box_hi[None])  # [N, M]
    box_d = jnp.where(box_mask[None, :], box_d, jnp.inf)
    return jnp.min(box_d, axis=-1) - radius


def pair_clearance(p0, p1, radius):
    """[N, N] (closest approach - r_i - r_j) of the discs' relative linear motion, +inf on the diagonal
    (:func:`segment_pair_distance` of every pair, as one fused loop)."""
    n = p0.shape[0]
    pair = segment_pair_distance(p0[:, None], p1[:, None], p0[None], p1[None]) - (radius[:, None] + radius[None, :])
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
    start_d = point_box_distance(p0[:, None], box_lo[None], box_hi[None])  # [N, M]
    bound = jnp.where(box_mask[None], start_d - length[:, None], jnp.inf)  # [N, M]
    cols = jnp.arange(box_lo.shape[0])[None]
    picks = []
    for _ in range(k):
        j = jnp.argmin(bound, axis=1)  # [N]
        picks.append(j)
        bound = jnp.where(cols == j[:, None], jnp.inf, bound)
    idx = jnp.stack(picks, axis=1)  # [N, k]
    d = segment_box_distance(p0[:, None], p1[:, None], box_lo[idx], box_hi[idx])  # [N, k]
    return jnp.min(jnp.where(box_mask[idx], d, jnp.inf), axis=1), jnp.min(bound, axis=1)
