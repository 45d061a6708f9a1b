"""Exact swept checks vs. dense sampling along random edges (property tests)."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from ldh_jax.exact import geometry
from ldh_jax.exact.dynamics import edge_check, propagate
from ldh_jax.instances.problem import Instance, to_problem

coord = st.floats(-3, 3, allow_nan=False)
size = st.floats(0.05, 2, allow_nan=False)
SAMPLES = 4001
S = np.linspace(0, 1, SAMPLES)

seg_box = jax.jit(geometry.segment_box_distance)
seg_pair = jax.jit(geometry.segment_pair_distance)


def sampled_box_distance(p0, p1, lo, hi):
    pts = p0[None] + S[:, None] * (p1 - p0)[None]
    d = np.maximum(np.maximum(lo - pts, pts - hi), 0)
    return np.sqrt((d**2).sum(-1)).min()


@settings(max_examples=300, deadline=None)
@given(coord, coord, coord, coord, coord, coord, size, size)
def test_segment_box_matches_dense_sampling(x0, y0, x1, y1, cx, cy, w, h):
    p0, p1 = np.array([x0, y0]), np.array([x1, y1])
    lo, hi = np.array([cx - w / 2, cy - h / 2]), np.array([cx + w / 2, cy + h / 2])
    exact = float(seg_box(*(jnp.asarray(a, jnp.float32) for a in (p0, p1, lo, hi))))
    dense = sampled_box_distance(p0, p1, lo, hi)
    step = np.linalg.norm(p1 - p0) / (SAMPLES - 1)
    assert exact <= dense + 1e-4  # never more optimistic than what sampling sees
    assert dense - exact <= step + 1e-4  # and as tight as the sampling resolution


@settings(max_examples=300, deadline=None)
@given(coord, coord, coord, coord, coord, coord, coord, coord)
def test_pair_distance_matches_dense_sampling(ax, ay, bx, by, cx, cy, dx, dy):
    a0, a1, b0, b1 = (np.array(v) for v in ([ax, ay], [bx, by], [cx, cy], [dx, dy]))
    exact = float(seg_pair(*(jnp.asarray(a, jnp.float32) for a in (a0, a1, b0, b1))))
    pa = a0[None] + S[:, None] * (a1 - a0)
    pb = b0[None] + S[:, None] * (b1 - b0)
    dense = np.linalg.norm(pa - pb, axis=-1).min()
    step = np.linalg.norm((a1 - a0) - (b1 - b0)) / (SAMPLES - 1)
    assert exact <= dense + 1e-4
    assert dense - exact <= step + 1e-4


def test_segment_through_box_is_zero_and_parallel_edges():
    lo, hi = jnp.array([0.0, 0.0]), jnp.array([1.0, 1.0])
    assert float(seg_box(jnp.array([-1.0, 0.5]), jnp.array([2.0, 0.5]), lo, hi)) == 0.0
    # Parallel to a face, 0.3 above it.
    np.testing.assert_allclose(float(seg_box(jnp.array([-1.0, 1.3]), jnp.array([2.0, 1.3]), lo, hi)), 0.3, atol=1e-6)
    # Passing a corner diagonally: closest approach at the corner.
    d = float(seg_box(jnp.array([1.6, 0.6]), jnp.array([0.6, 1.6]), lo, hi))
    np.testing.assert_allclose(d, 0.2 / np.sqrt(2), atol=1e-6)
    # Degenerate segment (a point).
    np.testing.assert_allclose(float(seg_box(jnp.array([2.0, 2.0]), jnp.array([2.0, 2.0]), lo, hi)), np.sqrt(2), atol=1e-6)


def _two_robot_instance(boxes=()):
    lo = np.array([b[0] for b in boxes], float).reshape(-1, 2)
    hi = np.array([b[1] for b in boxes], float).reshape(-1, 2)
    return Instance(np.zeros(2), np.full(2, 8.0), lo, hi,
                    np.array([[1.0, 1.0, 0, 0], [3.0, 1.0, 0, 0]]), np.array([[6.0, 6.0, 0, 0], [7.0, 7.0, 0, 0]]),
                    ("double_integrator",) * 2, np.full(2, 0.125), np.full(2, 0.5), np.full(2, 0.5))


check = jax.jit(edge_check)


def test_edge_check_catches_tunnelling_through_a_thin_wall():
    # A 0.05 m wall at x = 2; robot 0 jumps across it in one 0.75 s edge at 0.5 m/s... and
    # both end points are clear of the wall: only the swept check sees the collision.
    prob = to_problem(_two_robot_instance([((1.975, 0.0), (2.025, 3.0))]))
    x0 = jnp.array([[1.8, 1.0, 0.5, 0.0], [5.0, 5.0, 0.0, 0.0]])
    x1, ok = check(x0, jnp.zeros((2, 2)), jnp.array(0.75), prob, 0.0)
    assert not bool(ok)
    assert float(x1[0, 0]) > 2.025 + 0.125  # end point is beyond the wall and clear of it
    _, ok_short = check(x0, jnp.zeros((2, 2)), jnp.array(0.1), prob, 0.0)
    assert bool(ok_short)


def test_edge_check_catches_robots_crossing_between_nodes():
    prob = to_problem(_two_robot_instance())
    x0 = jnp.array([[2.0, 2.0, 0.5, 0.0], [2.375, 2.0, -0.5, 0.0]])  # head-on, 0.375 m apart
    x1, ok = check(x0, jnp.zeros((2, 2)), jnp.array(0.75), prob, 0.0)
    assert not bool(ok)
    # End points are 0.375 m apart again (they swapped): a node-only check would pass.
    assert abs(float(x1[0, 0] - x1[1, 0])) > 0.25


def test_edge_check_bounds():
    prob = to_problem(_two_robot_instance())
    x0 = jnp.array([[4.0, 4.0, 0.45, 0.0], [1.0, 6.0, 0.0, 0.0]])
    _, ok = check(x0, jnp.array([[0.5, 0.0], [0.0, 0.0]]), jnp.array(0.5), prob, 0.0)
    assert not bool(ok)  # speed 0.7 > 0.5
    _, ok = check(x0, jnp.array([[-0.6, 0.0], [0.0, 0.0]]), jnp.array(0.5), prob, 0.0)
    assert not bool(ok)  # acceleration 0.6 > 0.5
    _, ok = check(x0, jnp.array([[-0.5, 0.0], [0.0, 0.0]]), jnp.array(0.5), prob, 0.0)
    assert bool(ok)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.floats(0.3, 7.7), min_size=4, max_size=4),
       st.lists(st.floats(-0.35, 0.35), min_size=4, max_size=4),
       st.floats(0.1, 0.75))
def test_edge_check_agrees_with_dense_sampling(pos, vel, dt):
    inst = _two_robot_instance([((3.0, 3.0), (4.0, 4.0)), ((5.0, 1.0), (6.0, 2.0))])
    prob = to_problem(inst)
    x0 = np.array([[pos[0], pos[1], vel[0], vel[1]], [pos[2], pos[3], vel[2], vel[3]]], np.float32)
    _, ok = check(jnp.asarray(x0), jnp.zeros((2, 2)), jnp.asarray(dt, jnp.float32), prob, 0.0)
    s = np.linspace(0, dt, 2001)[:, None, None]
    p = x0[None, :, :2] + s * x0[None, :, 2:]  # [S, 2, 2]
    r = 0.125
    box_d = np.stack([np.sqrt((np.maximum(np.maximum(lo - p, p - hi), 0) ** 2).sum(-1))
                      for lo, hi in zip(inst.box_lo, inst.box_hi)])
    margin = min((box_d - r).min(), (np.linalg.norm(p[:, 0] - p[:, 1], axis=-1) - 2 * r).min(),
                 (p - r).min(), (8 - r - p).min())
    if abs(margin) > 2e-3:  # away from the boundary, the verdicts must agree
        assert bool(ok) == (margin > 0)


def test_propagate_is_the_euler_step():
    x = jnp.array([[1.0, 2.0, 0.5, -0.5]])
    np.testing.assert_allclose(propagate(x, jnp.array([[0.2, 0.4]]), 0.5), [[1.25, 1.75, 0.6, -0.3]])
