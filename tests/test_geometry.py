"""Exact swept checks vs. dense sampling along random edges (property tests)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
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


@pytest.mark.parametrize("n", [2, 64, 128])
def test_pair_clearance_is_the_one_pair_kernel_of_every_pair(n):
    """The [N, N] matrix (one fused loop) against segment_pair_distance pair by pair, at the team sizes the
    planner runs: within a few units of the last place (its products and sums may fuse into FMAs), exact on
    the diagonal, symmetric, and exact where no pair moves relative to another (the start of the matrix is
    then the distance of the starts)."""
    rng = np.random.default_rng(n)
    p0 = rng.uniform(0, 3 if n > 2 else 1, (n, 2)).astype(np.float32)  # crowded: many pairs closing in-step
    p1 = (p0 + rng.normal(0, 0.3, (n, 2))).astype(np.float32)
    p1[:3] = p0[:3]  # robots that stand still, some pairs with no relative motion
    radius = rng.uniform(0.1, 0.2, n).astype(np.float32)
    got = np.asarray(jax.jit(geometry.pair_clearance)(p0, p1, radius))
    one = jax.jit(jax.vmap(jax.vmap(geometry.segment_pair_distance, in_axes=(None, None, 0, 0)),
                           in_axes=(0, 0, None, None)))
    want = np.asarray(one(p0, p1, p0, p1)) - (radius[:, None] + radius[None, :])
    off = ~np.eye(n, dtype=bool)
    assert np.all(np.isinf(got[~off])) and np.all(np.isfinite(got[off]))
    np.testing.assert_allclose(got[off], want[off], rtol=0, atol=4e-6)
    np.testing.assert_array_equal(got, got.T)
    still = np.asarray(jax.jit(geometry.pair_clearance)(p0, p0, radius))
    dist = np.sqrt(((p0[:, None] - p0[None]) ** 2).sum(-1)) - (radius[:, None] + radius[None, :])
    np.testing.assert_allclose(still[off], dist[off], rtol=1e-6, atol=1e-6)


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


def _screen_cases(rng, inst, count, step):
    """Edges of every robot of ``inst`` from random free-ish states: x0 [count, N, 4], u [count, N, 2]."""
    n = inst.num_robots
    pos = rng.uniform(inst.workspace_min + 0.2, inst.workspace_max - 0.2, (count, n, 2))
    vel = rng.normal(size=(count, n, 2)) * step
    u = rng.normal(size=(count, n, 2)) * 0.2
    return (jnp.asarray(np.concatenate([pos, vel], -1), jnp.float32), jnp.asarray(u, jnp.float32))


def test_screened_edge_check_gives_the_full_checks_verdict_and_measures_the_rest_only_when_unsure():
    # edge_check's screen: the k boxes nearest each robot measured exactly, the others only where their bound does
    # not clear a robot that the k clear. The verdicts must be the full check's, vmapped (the one-trip loop of a
    # batch) as the planner runs it: on a paper map's cells (closed-loop steps: the bound always clears the rest)
    # and on a cluster of small boxes (more than k of them near one robot: the full measure runs).
    from ldh_jax.exact.dynamics import STEP_SCREEN, _boxes_clear
    from ldh_jax.generate import EVAL_SEED, generate_maps

    rng = np.random.default_rng(3)
    paper = generate_maps(2, 0.2, 1, EVAL_SEED)[0]  # the paper's cells (one box each), two robots
    # Eight 1 cm boxes on a ring of 0.165 m around (2, 2): from its centre, a robot (0.125 m) moving 5 cm in a step
    # has them all at about the same bound, and the box ahead of it may be one the k nearest leave out.
    ring = [(2.0 + 0.165 * np.cos(a), 2.0 + 0.165 * np.sin(a)) for a in np.arange(8) * np.pi / 4]
    cluster = [((x - 0.005, y - 0.005), (x + 0.005, y + 0.005)) for x, y in ring]
    small = _two_robot_instance(cluster + [((5.0, 5.0), (6.0, 6.0))])
    for inst, step, dts, want_unsure in ((paper, 0.2, (0.1,), False), (small, 0.2, (0.1,), True)):
        prob = to_problem(inst)
        assert prob.box_lo.shape[0] > STEP_SCREEN
        x0, u = _screen_cases(rng, inst, 4000, step)
        if inst is small:  # robot 0 inside the ring, at up to its speed limit
            speed = 0.5 * np.sqrt(rng.uniform(0, 1, 4000))[:, None]
            heading = rng.uniform(0, 2 * np.pi, 4000)
            x0 = x0.at[:, 0].set(jnp.asarray(np.concatenate([2.0 + rng.normal(size=(4000, 2)) * 0.01, speed * np.stack(
                [np.cos(heading), np.sin(heading)], 1)], 1), jnp.float32))
            u = u.at[:, 0].set(0.0)
        for dt in dts:
            full = jax.jit(jax.vmap(lambda x, v: edge_check(x, v, dt, prob)[1]))(x0, u)
            screened = jax.jit(jax.vmap(lambda x, v: edge_check(x, v, dt, prob, screen=STEP_SCREEN)[1]))(x0, u)
            np.testing.assert_array_equal(np.asarray(screened), np.asarray(full))
            assert 0.05 < float(jnp.mean(full)) < 0.95  # both verdicts are common
            # Where the k nearest clear every robot, the bound of the others decides whether to measure them.
            near, rest = jax.vmap(lambda x, v: geometry.nearest_boxes(
                x[:, :2], propagate(x, v, dt)[:, :2], prob.box_lo, prob.box_hi, prob.box_mask, STEP_SCREEN))(x0, u)
            clear = jnp.all(near - prob.radius >= 0, axis=1)
            unsure = clear & jnp.any(rest - prob.radius < 0, axis=1)
            assert bool(jnp.any(unsure)) == want_unsure, (dt, int(jnp.sum(unsure)))
            # The unbatched path (a one-trip loop that runs or not) gives the same verdicts.
            one = jax.jit(lambda x, v: _boxes_clear(x[:, :2], propagate(x, v, dt)[:, :2], prob, 0.0, STEP_SCREEN))
            boxes = jax.jit(lambda x, v: jnp.min(geometry.box_clearance(
                x[:, :2], propagate(x, v, dt)[:, :2], prob.radius, prob.box_lo, prob.box_hi, prob.box_mask)) >= 0)
            for i in np.flatnonzero(np.asarray(unsure))[:20].tolist() + list(range(20)):
                assert bool(one(x0[i], u[i])) == bool(boxes(x0[i], u[i]))


def test_nearest_boxes_are_exact_on_the_picks_and_bound_the_others():
    rng = np.random.default_rng(5)
    lo = rng.uniform(0, 7, (30, 2))
    hi = lo + rng.uniform(0.05, 1.0, (30, 2))
    mask = np.arange(30) < 27  # three padded boxes, never picked
    p0 = rng.uniform(0, 8, (50, 2))
    p1 = p0 + rng.normal(size=(50, 2)) * 0.3
    args = [jnp.asarray(a, jnp.float32) for a in (p0, p1, lo, hi)]
    near, rest = jax.jit(geometry.nearest_boxes, static_argnums=5)(*args, jnp.asarray(mask), 4)
    all_d = np.asarray(jax.vmap(jax.vmap(geometry.segment_box_distance, (None, None, 0, 0)), (0, 0, None, None))(*args))
    all_d = np.where(mask[None], all_d, np.inf)
    bound = np.sqrt((np.maximum(np.maximum(lo[None] - p0[:, None], p0[:, None] - hi[None]), 0) ** 2).sum(-1))
    bound = np.where(mask[None], bound - np.linalg.norm(p1 - p0, axis=1)[:, None], np.inf)
    order = np.argsort(bound, axis=1, kind="stable")
    picked = np.take_along_axis(all_d, order[:, :4], axis=1)
    np.testing.assert_allclose(np.asarray(near), picked.min(axis=1), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.asarray(rest), np.take_along_axis(bound, order[:, 4:5], axis=1)[:, 0], atol=1e-5)
    others = np.take_along_axis(all_d, order[:, 4:], axis=1)
    assert np.all(others.min(axis=1) >= np.asarray(rest) - 1e-5)  # the bound holds for every box left out
