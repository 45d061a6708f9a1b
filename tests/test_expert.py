"""The centralized expert: roadmap geometry, CBS on hand-made conflicts, refined trajectories."""

import numpy as np
import pytest

from ldh_jax.expert import ExpertConfig, solve_expert
from ldh_jax.expert.cbs import Constraints, bfs_distances, cbs, find_conflicts, path_moves, space_time_astar
from ldh_jax.expert.roadmap import build_roadmap, segment_segment_closest
from ldh_jax.generate import generate_maps
from ldh_jax.instances.problem import Instance
from ldh_jax.exact.validator import validate

R = 0.125
D_SAFE = 2 * R + 0.06


def make_instance(starts, goals, boxes=(), size=(8.0, 8.0), robot="double_integrator"):
    from ldh_jax.instances.robots import ROBOT_TYPES

    rt = ROBOT_TYPES[robot]
    n = len(starts)
    lo = np.array([b[0] for b in boxes], float).reshape(-1, 2)
    hi = np.array([b[1] for b in boxes], float).reshape(-1, 2)
    rest = lambda ps: np.array([[x, y, 0.0, 0.0] for x, y in ps])  # noqa: E731
    return Instance(np.zeros(2), np.asarray(size, float), lo, hi, rest(starts), rest(goals), (robot,) * n,
                    np.full(n, rt.radius), np.full(n, rt.max_velocity), np.full(n, rt.max_acceleration), name="hand")


def corridor_instance():
    """A 1 m wide corridor y in [1, 2] along x in [0, 5] with one pocket above x in [2, 3]."""
    boxes = [((0, 0), (5, 1)), ((0, 2), (2, 3)), ((3, 2), (5, 3))]
    return make_instance([(0.5, 1.5), (4.5, 1.5)], [(4.5, 1.5), (0.5, 1.5)], boxes, size=(5.0, 3.0))


def test_segment_distance_matches_dense_sampling():
    rng = np.random.default_rng(0)
    a0, a1, b0, b1 = (rng.uniform(0, 2, (200, 2)) for _ in range(4))
    pa, pb, d = segment_segment_closest(a0, a1, b0, b1)
    s = np.linspace(0, 1, 401)
    pts_a = a0[:, None] + s[None, :, None] * (a1 - a0)[:, None]
    pts_b = b0[:, None] + s[None, :, None] * (b1 - b0)[:, None]
    dense = np.linalg.norm(pts_a[:, :, None] - pts_b[:, None, :], axis=-1).min(axis=(1, 2))
    assert np.all(d <= dense + 1e-9) and np.all(dense - d < 0.01)
    assert np.allclose(np.linalg.norm(pa - pb, axis=-1)[d > 0], d[d > 0])


def test_roadmap_nodes_and_edges_clear_odd_boxes():
    inst = make_instance([(0.5, 0.5)], [(7.5, 7.5)], [((2.1, 1.3), (3.4, 2.0)), ((5.0, 4.2), (5.3, 7.9))])
    rm = build_roadmap(inst, spacing=0.5, margin=0.02, d_safe=D_SAFE)
    p = rm.positions
    gap = np.maximum(np.maximum(inst.box_lo[None] - p[:, None], p[:, None] - inst.box_hi[None]), 0)
    assert np.linalg.norm(gap, axis=-1).min() >= R + 0.02 - 1e-9
    a, b = p[rm.move_from], p[rm.move_to]
    s = np.linspace(0, 1, 101)
    pts = a[:, None] + s[None, :, None] * (b - a)[:, None]
    gap = np.maximum(np.maximum(inst.box_lo[None, None] - pts[:, :, None], pts[:, :, None] - inst.box_hi[None, None]), 0)
    assert np.linalg.norm(gap, axis=-1).min() >= R
    assert np.isfinite(bfs_distances(rm, int(rm.goal_nodes[0]))[rm.start_nodes[0]])


def test_conflict_table_covers_swaps_following_and_crossings():
    inst = make_instance([(1.0, 1.0)], [(3.0, 3.0)])
    rm = build_roadmap(inst, spacing=0.5, margin=0.02, d_safe=D_SAFE)
    node = {tuple(np.round(q, 3)): k for k, q in enumerate(rm.positions)}

    def move(u, v):
        u, v = node[u], node[v]
        ms = rm.node_moves[u]
        return int(ms[0]) if u == v else int(ms[rm.move_to[ms] == v][0])

    assert rm.moves_conflict(move((1, 1), (1.5, 1)), move((1.5, 1), (1, 1)))  # swap
    assert rm.moves_conflict(move((1, 1), (1.5, 1)), move((1.5, 1), (2, 1)))  # following
    assert rm.moves_conflict(move((1, 1), (1.5, 1.5)), move((1.5, 1), (1, 1.5)))  # crossing diagonals
    assert rm.moves_conflict(move((1, 1), (1, 1)), move((1, 1.5), (1, 1)))  # vertex
    assert not rm.moves_conflict(move((1, 1), (1.5, 1)), move((1, 1.5), (1.5, 1.5)))  # parallel lanes


def test_astar_respects_vertex_and_move_constraints():
    inst = make_instance([(1.0, 1.0)], [(3.0, 1.0)])
    rm = build_roadmap(inst, spacing=0.5, margin=0.02, d_safe=D_SAFE)
    s, g = int(rm.start_nodes[0]), int(rm.goal_nodes[0])
    h = bfs_distances(rm, g)
    free = space_time_astar(rm, s, g, h, Constraints(), None, 50)
    assert len(free) - 1 == 4
    cons = Constraints().add_vertex(free[2], 2).add_vertex(g, 6)
    path = space_time_astar(rm, s, g, h, cons, None, 50)
    assert path[2] != free[2] and len(path) - 1 >= 7 and path[-1] == g


def test_cbs_resolves_swap_in_corridor_with_pocket():
    rm = build_roadmap(corridor_instance(), spacing=0.5, margin=0.02, d_safe=D_SAFE)
    paths = cbs(rm, suboptimality=1.0, time_limit=30.0)
    horizon = max(len(p) for p in paths)
    assert find_conflicts(rm, np.stack([path_moves(rm, p, horizon) for p in paths]))[0] == 0
    assert [p[0] for p in paths] == list(rm.start_nodes) and [p[-1] for p in paths] == list(rm.goal_nodes)
    pocket = [k for k, q in enumerate(rm.positions) if q[1] > 1.75]
    assert any(v in pocket for p in paths for v in p)  # one robot had to step aside


def test_expert_refines_corridor_swap_into_valid_trajectory():
    inst = corridor_instance()
    res = solve_expert(inst, ExpertConfig())
    assert res.kept, res.reason
    sol = res.solution
    report = validate(inst, sol)
    assert report.valid, report.errors
    assert report.min_pair_distance >= 2 * R
    for i, r in enumerate(sol.robots):
        assert np.allclose(r.states[0], inst.starts[i])
        assert np.linalg.norm(r.states[-1, :2] - inst.goals[i, :2]) < 1e-3
        assert np.linalg.norm(r.states[-1, 2:]) < 1e-3  # at rest at the goal
    assert np.allclose(sol.robots[0].durations, ExpertConfig().refine.dt)


def test_expert_on_generated_maps_validates():
    for inst in generate_maps(4, 0.2, 2, seed=3):
        res = solve_expert(inst)
        assert res.kept, res.reason
        assert validate(inst, res.solution).valid


def test_expert_drops_unreachable_goal_with_reason():
    wall = [((3.0, 0.0), (3.5, 8.0))]
    res = solve_expert(make_instance([(1.0, 1.0)], [(6.0, 6.0)], wall))
    assert not res.kept and res.reason == "unreachable" and res.solution is None


def test_a_goal_cut_off_from_its_start_is_refused_before_the_conflict_table():
    # The roadmap's parts are read off its edges; the conflict table of a fine grid (millions of candidate
    # pairs) is never built for a map no grid path solves.
    from ldh_jax.expert.roadmap import Unreachable

    inst = make_instance([(1.0, 1.0), (5.0, 1.0)], [(2.0, 6.0), (6.0, 6.0)], [((3.0, 0.0), (3.5, 8.0))])
    build_roadmap(inst, spacing=0.5, margin=0.02, d_safe=D_SAFE)  # each goal on its own start's side
    crossed = make_instance([(1.0, 1.0), (5.0, 1.0)], [(2.0, 6.0), (1.0, 6.0)], [((3.0, 0.0), (3.5, 8.0))])
    with pytest.raises(Unreachable, match="robot 1's goal"):
        build_roadmap(crossed, spacing=0.5, margin=0.02, d_safe=D_SAFE)


def test_a_passage_narrower_than_the_grid_step_is_planned_on_a_finer_grid():
    # A wall at x in [3, 3.5] with a 0.4 m gap at y in [2.6, 3.0]: no node of the 0.5 m grid lies in the gap with the
    # robot's clearance (0.145 m), so that grid joins neither side to the other; a finer one has a row through it.
    # The expert drops the map without the finer grids and keeps it with them.
    wall = [((3.0, 0.0), (3.5, 2.6)), ((3.0, 3.0), (3.5, 8.0))]
    inst = make_instance([(1.0, 2.75)], [(6.0, 2.75)], wall)
    coarse = solve_expert(inst, ExpertConfig(finer_grids=0))
    assert not coarse.kept and coarse.reason in ("unreachable", "roadmap_disconnected"), coarse.reason
    res = solve_expert(inst)
    assert res.kept, res.reason
    assert res.solution.meta["spacing"] < ExpertConfig().spacing
    assert validate(inst, res.solution).valid


def test_expert_keeps_starts_closer_than_its_conflict_distance():
    # 0.28 m apart: valid discs (0.25 m), closer than the default d_safe (0.31 m): the expert shrinks its own margin.
    inst = make_instance([(1.0, 1.0), (1.28, 1.0)], [(5.0, 5.0), (6.0, 6.0)])
    res = solve_expert(inst)
    assert res.kept, res.reason
    assert validate(inst, res.solution).valid


def test_expert_keeps_db_cbs_robots_placed_close_together():
    # db-CBS's robot (0.15 m): goals 0.31 m apart, discs 1 cm apart.
    inst = make_instance([(1.0, 1.0), (1.0, 3.0)], [(4.0, 2.0), (4.31, 2.0)], robot="double_integrator_0")
    res = solve_expert(inst)
    assert res.kept, res.reason
    assert validate(inst, res.solution).valid


def test_expert_time_stretch_retry_recovers_from_too_short_steps():
    # 0.4 s per 0.5 m step is beyond ||v|| <= 0.5: the first QP is infeasible, the stretch fixes it.
    inst = make_instance([(1.0, 1.0), (3.0, 1.0)], [(3.0, 1.0), (1.0, 1.0)])
    res = solve_expert(inst, ExpertConfig(step_time=0.4, stretch=2.0, max_retries=3))
    assert res.kept and res.retries >= 1
    assert res.solution.meta["step_time"] >= 0.8 - 1e-9
    assert validate(inst, res.solution).valid
