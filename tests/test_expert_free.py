"""The expert on free-placement maps: starts near boxes and walls, two robots in one cell, and its fallbacks."""

import numpy as np
import pytest

import ldh_jax.expert.solve as solve_mod
from ldh_jax.exact.validator import validate
from ldh_jax.expert import ExpertConfig, RefineConfig, solve_expert
from ldh_jax.expert.cbs import SearchFailed, find_conflicts, path_moves, prioritized
from ldh_jax.expert.refine import RefineFailed, corridors, keep_clear
from ldh_jax.expert.roadmap import build_roadmap, segment_box_closest
from tests.test_expert import D_SAFE, R, corridor_instance, make_instance


def assert_kept_and_valid(inst, config=ExpertConfig()):
    res = solve_expert(inst, config)
    assert res.kept, res.reason
    report = validate(inst, res.solution)  # the JAX and the float64 reference validators
    assert report.valid and report.reference.valid, report.errors
    for i, r in enumerate(res.solution.robots):
        assert np.allclose(r.states[0], inst.starts[i])
        assert np.linalg.norm(r.states[-1, :2] - inst.goals[i, :2]) < 1e-3
    return res, report


def test_segment_box_closest_matches_dense_sampling():
    rng = np.random.default_rng(1)
    p0, p1 = rng.uniform(0, 3, (300, 2)), rng.uniform(0, 3, (300, 2))
    p1[:20] = p0[:20]  # points as well as segments
    lo = rng.uniform(0.5, 2.0, (300, 2))
    hi = lo + rng.uniform(0.1, 1.0, (300, 2))
    q_seg, q_box, d = segment_box_closest(p0, p1, lo, hi)
    s = np.linspace(0, 1, 2001)[:, None, None]
    pts = p0 + s * (p1 - p0)  # [S, 300, 2]
    dense = np.linalg.norm(np.maximum(np.maximum(lo - pts, pts - hi), 0), axis=-1).min(axis=0)
    assert np.all(d <= dense + 1e-9) and np.all(dense - d < 2e-3)
    assert np.any(d == 0) and np.any(d > 0)
    assert np.allclose(np.linalg.norm(q_seg - q_box, axis=-1), d)
    assert np.all(np.abs(q_box - np.clip(q_box, lo, hi)) < 1e-12)  # on the box
    assert np.allclose(point_on_segment_gap(q_seg, p0, p1), 0, atol=1e-9)


def point_on_segment_gap(q, a, b):
    ab = b - a
    t = np.clip(np.sum((q - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-300), 0, 1)
    return np.linalg.norm(a + t[:, None] * ab - q, axis=-1)


# A start 2.5 cm (disc surface to box) below a box's lower face, off the 0.5 m grid.
BOX = ((2.0, 2.0), (3.0, 3.0))
NEAR_BOX = (2.63, 2.0 - R - 0.025)


def test_start_next_to_box_joins_roadmap_with_clear_edge():
    inst = make_instance([NEAR_BOX], [(6.0, 6.0)], [BOX])
    rm = build_roadmap(inst, spacing=0.5, margin=0.02, d_safe=D_SAFE)
    s = int(rm.start_nodes[0])
    edges = rm.node_moves[s][1:]
    assert len(edges)
    a, b = rm.positions[rm.move_from[edges]], rm.positions[rm.move_to[edges]]
    clear = segment_box_closest(a, b, inst.box_lo[0], inst.box_hi[0])[2]
    assert np.all(clear >= R + 0.025 - 1e-9)  # never closer than the start itself


def test_start_next_to_box_is_kept():
    res, report = assert_kept_and_valid(make_instance([NEAR_BOX, (6.5, 1.0)], [(5.5, 5.5), (1.0, 6.5)], [BOX]))
    assert report.min_obstacle_clearance > 0


def test_start_and_goal_next_to_walls_are_kept():
    # 2 cm from the left wall and from the floor: the 5 cm wall clearance cannot hold there.
    c = R + 0.02
    assert_kept_and_valid(make_instance([(c, 3.3), (4.1, c)], [(4.2, 7.0 - c), (8.0 - c, 2.6)]))


def test_off_grid_start_in_a_slot_reaches_out_to_the_roadmap():
    # A 0.28 m wide slot between two boxes holds the start: no grid node fits in the slot
    # (they need r + 2 cm), so the nearest one is 1.2 m away, straight up at its mouth.
    boxes = [((1.0, 0.0), (1.86, 3.0)), ((2.14, 0.0), (3.0, 3.0))]
    inst = make_instance([(2.0, 2.3)], [(6.0, 6.0)], boxes)
    rm = build_roadmap(inst, spacing=0.5, margin=0.02, d_safe=D_SAFE)
    s = int(rm.start_nodes[0])
    ends = rm.positions[rm.move_to[rm.node_moves[s][1:]]]
    assert np.allclose(ends, [[2.0, 3.5]])
    assert_kept_and_valid(inst)


def test_two_robots_in_one_cell_are_kept():
    # Both start in the cell [1, 2]^2 and both goals share the cell [4, 5] x [1, 2]: the plan
    # brings their segments closer than 2 r + 2 eps (the corridor clearance has to shrink).
    inst = make_instance([(1.39, 1.45), (1.83, 1.54)], [(4.33, 1.32), (4.78, 1.31)], [BOX], size=(6.0, 4.0))
    assert_kept_and_valid(inst)


def test_keep_clear_keeps_eps_where_it_fits_else_half_the_room():
    assert np.allclose(keep_clear(np.array([0.3, 0.05, 0.04, 0.0, -0.1]), 0.05), [0.05, 0.05, 0.02, 0.0, 0.0])


def test_corridor_between_segments_closer_than_2r_plus_2eps():
    # Two parallel segments 0.31 m apart (CBS's d_safe): 2 eps = 0.1 m does not fit in the
    # 0.06 m between the discs, so each side keeps 0.015 m and gets 0.015 m of room.
    inst = make_instance([(1.0, 1.0), (1.0, 1.31)], [(2.0, 1.0), (2.0, 1.31)])
    seg0 = np.array([[[1.0, 1.0]], [[1.0, 1.31]]])
    seg1 = np.array([[[2.0, 1.0]], [[2.0, 1.31]]])
    (hs0,), (hs1,) = corridors(seg0, seg1, inst, RefineConfig())[0]
    (n0, b0), (n1, b1) = hs0, hs1
    assert np.allclose(n0, [[0, 1]]) and np.allclose(b0, [1.0 + 0.015])
    assert np.allclose(n1, [[0, -1]]) and np.allclose(b1, [-(1.31 - 0.015)])
    with pytest.raises(RefineFailed, match="corridor_overlap"):  # 0.24 m: closer than 2 r, no corridor
        corridors(seg0, np.array([[[2.0, 1.0]], [[2.0, 1.24]]]), inst, RefineConfig())


def test_shrunk_room_gives_side_by_side_diagonals_room():
    # Parallel diagonal lanes 0.5 / sqrt(2) = 0.354 m apart: eps = 0.05 fits beside the discs,
    # but leaves each robot 0.0018 m to move in; with min_room = 0.05 each keeps and gets half.
    inst = make_instance([(1.0, 1.0), (1.5, 1.0)], [(1.5, 1.5), (2.0, 1.5)])
    seg0 = np.array([[[1.0, 1.0]], [[1.5, 1.0]]])
    seg1 = seg0 + 0.5
    half = 0.5 * (0.5 / np.sqrt(2) - 2 * R)
    for min_room, room in ((0.0, half - 0.05), (0.05, 0.5 * half)):
        (((n0, b0),), _), _, _ = corridors(seg0, seg1, inst, RefineConfig(min_room=min_room))
        reach = np.max(n0 @ np.array([[1.0, 1.0], [1.5, 1.5]]).T)
        assert np.isclose(b0[0] - reach, room)


def test_second_pass_with_roomier_corridors_after_every_stretch_fails(monkeypatch):
    real, calls = solve_mod.refine, []

    def refine(seg0, seg1, inst, n_sub, cfg, ends=None):
        calls.append(cfg.min_room)
        if cfg.min_room == 0.0:
            raise RefineFailed("qp_infeasible")
        return real(seg0, seg1, inst, n_sub, cfg, ends)

    monkeypatch.setattr(solve_mod, "refine", refine)
    inst = make_instance([(1.0, 1.0), (3.0, 1.0)], [(3.0, 3.0), (1.0, 3.0)])
    res, _ = assert_kept_and_valid(inst, ExpertConfig(max_retries=2))
    assert calls[:3] == [0.0] * 3 and set(calls[3:]) == {0.05} and res.retries == len(calls) - 1
    assert res.solution.meta["min_room"] == 0.05 and res.solution.meta["retries"] == res.retries
    calls.clear()
    res = solve_expert(inst, ExpertConfig(max_retries=2, shrunk_room=None))
    assert not res.kept and res.reason == "qp_infeasible" and calls == [0.0] * 3


def test_prioritized_planning_resolves_swap_in_corridor_with_pocket():
    rm = build_roadmap(corridor_instance(), spacing=0.5, margin=0.02, d_safe=D_SAFE)
    paths = prioritized(rm)
    horizon = max(len(p) for p in paths)
    assert find_conflicts(rm, np.stack([path_moves(rm, p, horizon) for p in paths]))[0] == 0
    assert [p[0] for p in paths] == list(rm.start_nodes) and [p[-1] for p in paths] == list(rm.goal_nodes)
    pocket = [k for k, q in enumerate(rm.positions) if q[1] > 1.75]
    assert any(v in pocket for p in paths for v in p)  # one robot had to step aside


def test_prioritized_planning_where_cbs_gives_up(monkeypatch):
    def cbs(*args, **kwargs):
        raise SearchFailed("cbs_timeout")

    monkeypatch.setattr(solve_mod, "cbs", cbs)
    inst = corridor_instance()
    res, _ = assert_kept_and_valid(inst)
    assert res.solution.meta["discrete"] == "prioritized"
    res = solve_expert(inst, ExpertConfig(prioritized_time_limit=0.0))
    assert not res.kept and res.reason == "cbs_timeout"
