"""Grid roadmap of a map and the geometric move-conflict table used by the discrete planner.

Nodes are grid points at spacing ``h`` (default 0.5 m, finer than the 1 m obstacle cells)
whose disc of radius ``r + margin`` clears every box and the walls; edges join 8-connected
neighbours whose swept disc clears every box. Starts and goals that are not grid points
become extra nodes joined to the grid nodes (and each other) within 1.5 h by straight
segments that clear every box exactly, by r + margin or by the point's own clearance where
it is closer (a free-placement start 2 cm from a box); one with no such edge reaches
further out. Boxes may have any size and position.

A *move* is one discrete time step of one robot: a wait ``(u, u)`` or an edge ``(u, v)``.
Two moves taken in the same step *conflict* when their segments come closer than
``d_safe`` (> 2r). This one geometric rule covers vertex conflicts, swaps, a robot entering
a node another is leaving, and crossing diagonals, and it is what makes the continuous
refinement possible: the segments of two robots in one step are then separated by a
hyperplane with room ``d_safe - 2r`` to spare (see :mod:`ldh_jax.expert.refine`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ldh_jax.exact.reference import segment_box_distance
from ldh_jax.instances.problem import Instance

WAIT = 0  # move slot of the wait move in each node's move list


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def point_segment_closest(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest point on segment a->b to p ([..., 2] each) and its distance [...]."""
    d = b - a
    dd = np.sum(d * d, axis=-1)
    s = np.where(dd > 0, np.sum((p - a) * d, axis=-1) / np.where(dd > 0, dd, 1.0), 0.0)
    q = a + np.clip(s, 0.0, 1.0)[..., None] * d
    return q, np.linalg.norm(p - q, axis=-1)


def segment_segment_closest(a0, a1, b0, b1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact closest points (on a, on b) and distance of 2-D segments ([..., 2] each).

    Non-crossing segments have a closest pair with one point at an end point, so the least
    of the four end-point projections is exact; crossing segments have distance 0.
    """
    cands = []
    for p, s0, s1, p_on_a in ((a0, b0, b1, True), (a1, b0, b1, True), (b0, a0, a1, False), (b1, a0, a1, False)):
        q, dist = point_segment_closest(p, s0, s1)
        cands.append((dist, p, q) if p_on_a else (dist, q, p))
    dist = np.stack([c[0] for c in cands])  # [4, ...]
    k = np.argmin(dist, axis=0)
    pa = np.choose(k[..., None], [c[1] for c in cands]) if np.ndim(k) else cands[int(k)][1]
    pb = np.choose(k[..., None], [c[2] for c in cands]) if np.ndim(k) else cands[int(k)][2]
    best = np.min(dist, axis=0)
    da, db = a1 - a0, b1 - b0
    o1, o2 = _cross(da, b0 - a0), _cross(da, b1 - a0)
    o3, o4 = _cross(db, a0 - b0), _cross(db, a1 - b0)
    crossing = (o1 * o2 < 0) & (o3 * o4 < 0)
    return pa, pb, np.where(crossing, 0.0, best)


def segment_box_clearance(p0: np.ndarray, p1: np.ndarray, lo: np.ndarray, hi: np.ndarray, samples: int = 17) -> np.ndarray:
    """Lower bound on the distance from segments p0->p1 [S, 2] to boxes [M, 2] -> [S, M].

    The distance is 1-Lipschitz along the segment, so the sampled minimum minus half the
    sample spacing is a guaranteed lower bound (conservative by at most that spacing).
    """
    s = np.linspace(0.0, 1.0, samples)
    pts = p0[:, None, :] + s[None, :, None] * (p1 - p0)[:, None, :]  # [S, K, 2]
    gap = np.maximum(np.maximum(lo[None, None] - pts[:, :, None], pts[:, :, None] - hi[None, None]), 0.0)
    d = np.sqrt(np.sum(gap * gap, axis=-1)).min(axis=1)  # [S, M]
    length = np.linalg.norm(p1 - p0, axis=-1)
    return d - 0.5 * length[:, None] / (samples - 1)


def segment_box_closest(p0: np.ndarray, p1: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Exact closest points (on the segment, on the box) and distance of segments p0->p1 and
    axis-aligned boxes [lo, hi]; all [..., 2] (broadcast) -> [..., 2], [..., 2], [...]. Where only
    the distance is needed, :func:`ldh_jax.exact.reference.segment_box_distance` gives it.

    Disjoint convex polygons are closest at a vertex of one of them, so the least of the
    end points' projections onto the box and the corners' projections onto the segment is
    exact; a segment that meets the box (slab clipping) has distance 0 (points: its first
    point inside).
    """
    p0, p1, lo, hi = np.broadcast_arrays(*(np.asarray(x, float) for x in (p0, p1, lo, hi)))
    corners = [lo, np.stack([lo[..., 0], hi[..., 1]], -1), np.stack([hi[..., 0], lo[..., 1]], -1), hi]
    cands = [(p, np.clip(p, lo, hi)) for p in (p0, p1)]
    cands += [(point_segment_closest(c, p0, p1)[0], c) for c in corners]
    on_seg = np.stack([c[0] for c in cands])  # [6, ..., 2]
    on_box = np.stack([c[1] for c in cands])
    dist = np.linalg.norm(on_seg - on_box, axis=-1)  # [6, ...]
    k = np.argmin(dist, axis=0)[None, ..., None]
    q_seg = np.take_along_axis(on_seg, k, axis=0)[0]
    q_box = np.take_along_axis(on_box, k, axis=0)[0]
    d = p1 - p0
    moving = d != 0.0
    safe = np.where(moving, d, 1.0)
    t_lo, t_hi = (lo - p0) / safe, (hi - p0) / safe
    inside = (p0 >= lo) & (p0 <= hi)
    enter = np.where(moving, np.minimum(t_lo, t_hi), np.where(inside, -np.inf, np.inf)).max(axis=-1)
    leave = np.where(moving, np.maximum(t_lo, t_hi), np.where(inside, np.inf, -np.inf)).min(axis=-1)
    meets = np.maximum(enter, 0.0) <= np.minimum(leave, 1.0)
    first = p0 + np.clip(enter, 0.0, 1.0)[..., None] * d
    q_seg = np.where(meets[..., None], first, q_seg)
    q_box = np.where(meets[..., None], first, q_box)
    return q_seg, q_box, np.where(meets, 0.0, np.min(dist, axis=0))


class Unreachable(ValueError):
    """A robot's goal lies in another part of the roadmap than its start: no grid path joins them."""


def _sorted_pairs(tree: cKDTree, radius: float) -> np.ndarray:
    """Every pair (i, j), i < j, of the tree's points within ``radius``, in lexicographic order -> [P, 2] int64.

    As ``sorted(tree.query_pairs(radius))`` gives them, without a Python set and sort of tuples (the
    conflict candidates of a fine grid are millions of pairs).
    """
    pairs = np.asarray(tree.query_pairs(radius, output_type="ndarray"), np.int64).reshape(-1, 2)
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


@dataclasses.dataclass(frozen=True)
class Roadmap:
    """Roadmap and move table of one instance. ``V`` nodes, ``E`` moves (waits included)."""

    positions: np.ndarray  # [V, 2] node positions [m]
    move_from: np.ndarray  # [E] node a move leaves
    move_to: np.ndarray  # [E] node a move reaches (== move_from for waits)
    node_moves: tuple  # [V] arrays of move ids leaving each node, the wait first
    conflict_keys: np.ndarray  # [C] sorted a * E + b for every conflicting move pair (both orders)
    conflict_ptr: np.ndarray  # [E + 1] CSR row pointers of the conflict table
    conflict_idx: np.ndarray  # [C] CSR column indices (moves conflicting with each move)
    start_nodes: np.ndarray  # [N]
    goal_nodes: np.ndarray  # [N]
    d_safe: float  # two moves closer than this conflict [m]

    @property
    def num_moves(self) -> int:
        return int(self.move_from.shape[0])

    def conflicting(self, move: int) -> np.ndarray:
        return self.conflict_idx[self.conflict_ptr[move]:self.conflict_ptr[move + 1]]

    def moves_conflict(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Elementwise: do moves a and b (int arrays, same shape) conflict?"""
        keys = np.asarray(a, np.int64) * self.num_moves + np.asarray(b, np.int64)
        pos = np.searchsorted(self.conflict_keys, keys)
        pos = np.minimum(pos, len(self.conflict_keys) - 1)
        return self.conflict_keys[pos] == keys


def build_roadmap(inst: Instance, spacing: float = 0.5, margin: float = 0.02, d_safe: float = 0.31,
                  reach: int = 3) -> Roadmap:
    """Grid roadmap for ``inst`` (see the module docstring).

    Args:
      spacing: grid step h [m]. margin: extra clearance of nodes and edges beyond the
        largest robot radius [m]. d_safe: move-conflict distance [m], must exceed 2 r_max.
      reach: a start or goal without a clear edge within 1.5 h looks up to (reach + 0.5) h away.
    Raises:
      ValueError: when a start or goal cannot be joined to the roadmap.
      Unreachable: (a ValueError) when a robot's goal is in another part of the roadmap than its start.
    """
    r = float(np.max(inst.radius)) + margin
    wmin, wmax = inst.workspace_min, inst.workspace_max
    kx = np.arange(int(np.floor((wmax[0] - wmin[0]) / spacing + 1e-9)) + 1)
    ky = np.arange(int(np.floor((wmax[1] - wmin[1]) / spacing + 1e-9)) + 1)
    gx, gy = np.meshgrid(wmin[0] + kx * spacing, wmin[1] + ky * spacing, indexing="ij")
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    lo, hi = inst.box_lo, inst.box_hi

    def node_ok(p: np.ndarray) -> np.ndarray:
        inside = np.all((p - r >= wmin - 1e-9) & (p + r <= wmax + 1e-9), axis=1)
        if len(lo) == 0:
            return inside
        return inside & (segment_box_clearance(p, p, lo, hi, samples=2).min(axis=1) >= r)

    def edge_ok(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        if len(lo) == 0 or len(a) == 0:
            return np.ones(len(a), bool)
        return segment_box_clearance(a, b, lo, hi).min(axis=1) >= r

    positions = grid[node_ok(grid)]
    # Starts and goals: reuse a coincident grid node, else add the point as a node. The
    # robot itself is in free space (checked on load), so only the margin may exclude it.
    endpoints = np.concatenate([inst.starts[:, :2], inst.goals[:, :2]])
    ids = []
    for p in endpoints:
        d = np.linalg.norm(positions - p, axis=1) if len(positions) else np.array([np.inf])
        k = int(np.argmin(d))
        if d[k] < 1e-6:
            ids.append(k)
        else:
            positions = np.concatenate([positions, p[None]])
            ids.append(len(positions) - 1)
    n = inst.num_robots
    num_grid = int(np.sum(node_ok(grid)))

    # Edges: grid 8-neighbours, tested against r + margin with the sampled lower bound.
    tree = cKDTree(positions)
    pairs = _sorted_pairs(tree, spacing * np.sqrt(2) * 1.01)
    pairs = pairs[(pairs[:, 0] < num_grid) & (pairs[:, 1] < num_grid)]
    pairs = pairs[edge_ok(positions[pairs[:, 0]], positions[pairs[:, 1]])] if len(pairs) else pairs
    # Start and goal nodes ("extra") join the grid nodes and each other within 1.5 h, with an
    # exact clearance test: the sampled bound loses up to a few cm next to the point itself,
    # which cut off free-placement starts 2 cm clear of a box. A point closer to a box than
    # r + margin keeps its own clearance along its edges (it cannot have more). An extra
    # node without an edge to a grid node reaches out further, one h at a time.
    extra = np.arange(num_grid, len(positions))
    own = np.full(len(positions), np.inf)
    if len(lo) and len(extra):
        own[extra] = np.min(segment_box_distance(positions[extra, None], positions[extra, None], lo, hi), axis=1)
    linked = np.zeros(len(positions), bool)
    more = []
    for radius in spacing * (np.arange(reach) + 1.5):
        todo = [int(e) for e in extra if not linked[e]]
        if not todo:
            break
        cand = np.array([(e, j) for e in todo for j in tree.query_ball_point(positions[e], radius) if j != e],
                        int).reshape(-1, 2)
        if len(cand) and len(lo):
            need = np.minimum(r, np.minimum(own[cand[:, 0]], own[cand[:, 1]])) - 1e-9
            clear = segment_box_distance(positions[cand[:, 0], None], positions[cand[:, 1], None], lo, hi)
            cand = cand[np.min(clear, axis=1) >= need]
        more.append(cand)
        linked[cand[cand[:, 1] < num_grid, 0]] = True  # rows are (extra node, neighbour)
    if more:
        pairs = np.unique(np.sort(np.concatenate([pairs] + more), axis=1), axis=0)

    v = len(positions)
    src = np.concatenate([np.arange(v), pairs[:, 0], pairs[:, 1]])
    dst = np.concatenate([np.arange(v), pairs[:, 1], pairs[:, 0]])
    order = np.lexsort((dst != src, src))  # group by source node, the wait first
    src, dst = src[order], dst[order]
    bounds = np.searchsorted(src, np.arange(v + 1))
    node_moves = tuple(np.arange(bounds[k], bounds[k + 1]) for k in range(v))
    for k in ids:
        if len(node_moves[k]) <= 1:
            raise ValueError(f"start or goal node at {positions[k].tolist()} has no clear edge to the roadmap")
    # A goal cut off from its start ends the search before the conflict table, the dearest part of a fine grid.
    _, part = connected_components(coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(v, v)),
                                   directed=False)
    cut = [i for i in range(n) if part[ids[i]] != part[ids[n + i]]]
    if cut:
        raise Unreachable(f"robot {cut[0]}'s goal is not connected to its start on the {spacing:g} m grid")

    # Conflicting move pairs: candidates by midpoint proximity, then the exact distance.
    a0, a1 = positions[src], positions[dst]
    mid = 0.5 * (a0 + a1)
    half = 0.5 * np.linalg.norm(a1 - a0, axis=1)
    reach = 2 * half.max() + d_safe
    cand = _sorted_pairs(cKDTree(mid), reach)
    # Segments are at least their midpoints' distance less both half lengths apart: most candidates of a
    # fine grid are cleared by that bound alone, before the exact distance.
    if len(cand):
        gap = np.linalg.norm(mid[cand[:, 0]] - mid[cand[:, 1]], axis=1) - half[cand[:, 0]] - half[cand[:, 1]]
        cand = cand[gap < d_safe + 1e-9]  # the slack: rounding never clears a pair the exact test keeps
    if len(cand):
        _, _, dist = segment_segment_closest(a0[cand[:, 0]], a1[cand[:, 0]], a0[cand[:, 1]], a1[cand[:, 1]])
        cand = cand[dist < d_safe]
    e = len(src)
    rows = np.concatenate([np.arange(e), cand[:, 0], cand[:, 1]])
    cols = np.concatenate([np.arange(e), cand[:, 1], cand[:, 0]])
    order = np.lexsort((cols, rows))
    rows, cols = rows[order], cols[order]
    return Roadmap(
        positions=positions,
        move_from=src,
        move_to=dst,
        node_moves=node_moves,
        conflict_keys=rows * e + cols,
        conflict_ptr=np.searchsorted(rows, np.arange(e + 1)),
        conflict_idx=cols,
        start_nodes=np.asarray(ids[:n]),
        goal_nodes=np.asarray(ids[n:]),
        d_safe=float(d_safe),
    )
