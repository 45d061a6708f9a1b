"""Discrete multi-robot planning on a roadmap: space-time A* under CBS (focal high level).

Time is discrete: in each step every robot takes one move (a wait or an edge). The low
level is space-time A* with unit step cost, constraints of two kinds, and ties broken by
the number of conflicts with the other robots' current paths (a conflict-avoidance
table). The high level is Conflict-Based Search whose open list is searched ECBS-style:
among nodes with cost <= ``w`` x the least open cost it expands the one with the fewest
conflicts, which makes it bounded-suboptimal (w = 1 is plain CBS).

Conflicts come from :class:`~ldh_jax.expert.roadmap.Roadmap` (segments closer than
``d_safe`` in the same step). A conflict whose end points are too close splits on vertex
constraints ``(robot, node, t+1)``; any other one (swap, following, crossing) splits on
move constraints ``(robot, move, t)``. Either split is complete: every conflict-free plan
obeys one of the two children.
"""

from __future__ import annotations

import collections
import dataclasses
import heapq
import itertools
import time

import numpy as np

from ldh_jax.expert.roadmap import Roadmap


@dataclasses.dataclass(frozen=True)
class Constraints:
    """One robot's constraints (immutable, shared between CBS nodes)."""

    vertex: frozenset = frozenset()  # {(node, t)}: not at node at time t
    move: frozenset = frozenset()  # {(move, t)}: not taking move in step t -> t+1

    def add_vertex(self, node: int, t: int) -> "Constraints":
        return Constraints(self.vertex | {(node, t)}, self.move)

    def add_move(self, move: int, t: int) -> "Constraints":
        return Constraints(self.vertex, self.move | {(move, t)})


class SearchFailed(Exception):
    """The discrete search found no plan within its limits; ``reason`` says which."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def bfs_distances(rm: Roadmap, goal: int) -> np.ndarray:
    """Steps from every node to ``goal`` over the roadmap [V] (inf when unreachable)."""
    dist = np.full(len(rm.positions), np.inf)
    dist[goal] = 0
    queue = collections.deque([goal])
    while queue:
        u = queue.popleft()
        for m in rm.node_moves[u][1:]:
            v = int(rm.move_to[m])  # edges are symmetric, so out-edges serve as in-edges
            if dist[v] == np.inf:
                dist[v] = dist[u] + 1
                queue.append(v)
    return dist


def path_moves(rm: Roadmap, path: list[int], length: int) -> np.ndarray:
    """Move ids [length] of a node path padded with waits at its last node."""
    nodes = list(path) + [path[-1]] * (length + 1 - len(path))
    out = np.empty(length, np.int64)
    for t in range(length):
        u, v = nodes[t], nodes[t + 1]
        moves = rm.node_moves[u]
        out[t] = moves[0] if u == v else moves[np.nonzero(rm.move_to[moves] == v)[0][0]]
    return out


def conflict_table(rm: Roadmap, others: list[np.ndarray]) -> np.ndarray:
    """Counts [T, E]: how many of the other robots' moves (each [T]) a move conflicts with."""
    cat = np.zeros((len(others[0]), rm.num_moves), np.int32)
    for moves in others:
        for t, m in enumerate(moves):
            cat[t, rm.conflicting(int(m))] += 1
    return cat


def space_time_astar(
    rm: Roadmap, start: int, goal: int, h: np.ndarray, cons: Constraints, cat: np.ndarray | None, max_time: int,
    w: float = 1.0,
) -> list[int] | None:
    """Node path start -> goal (one node per time step) under ``cons``, at most ``w`` x optimal.

    Focal search (the ECBS low level): of the open states with f <= w * f_min it expands
    the one with the fewest conflicts with the other robots (``cat``), then the lowest f.
    With unit step costs f is an integer, so open states live in buckets by f. The robot
    must be able to stay at the goal forever, so it arrives after the last constraint that
    touches the goal. Returns None when no path exists within ``max_time`` steps.
    """
    wait_goal = int(rm.node_moves[goal][0])
    t_min = 0
    for node, t in cons.vertex:
        if node == goal:
            t_min = max(t_min, t + 1)
    for move, t in cons.move:
        if move == wait_goal:
            t_min = max(t_min, t + 1)
    if (start, 0) in cons.vertex or not np.isfinite(h[start]):
        return None
    horizon = 0 if cat is None else cat.shape[0]
    tie = itertools.count()
    buckets: dict[int, list] = collections.defaultdict(list)  # f -> states (v, t) ever opened
    open_count: collections.Counter = collections.Counter()  # f -> states still open
    best = {(start, 0): 0}  # least conflicts found per state
    parent = {(start, 0): None}
    closed = set()
    focal: list = []  # (conflicts, f, -t, tiebreak, v, t) of open states with f <= bound
    f_min = int(h[start])
    bound = int(np.floor(w * f_min + 1e-9))
    buckets[f_min].append((start, 0))
    open_count[f_min] = 1
    heapq.heappush(focal, (0, f_min, 0, next(tie), start, 0))
    while focal:
        c, f, _, _, u, t = heapq.heappop(focal)
        if (u, t) in closed or c != best[(u, t)]:
            continue  # stale entry
        closed.add((u, t))
        open_count[f] -= 1
        if u == goal and t >= t_min:
            path = [(u, t)]
            while parent[path[-1]] is not None:
                path.append(parent[path[-1]])
            return [n for n, _ in reversed(path)]
        if t < max_time:
            row = cat[min(t, horizon - 1)] if horizon else None
            for m in rm.node_moves[u]:
                m = int(m)
                v = int(rm.move_to[m])
                key = (v, t + 1)
                if key in closed or key in cons.vertex or (m, t) in cons.move or not np.isfinite(h[v]):
                    continue
                cv = c + (int(row[m]) if row is not None else 0)
                if key in best and best[key] <= cv:
                    continue
                fv = t + 1 + int(h[v])  # >= f: the BFS heuristic is consistent
                if key not in best:
                    buckets[fv].append(key)
                    open_count[fv] += 1
                best[key] = cv
                parent[key] = (u, t)
                if fv <= bound:
                    heapq.heappush(focal, (cv, fv, -(t + 1), next(tie), v, t + 1))
        if open_count[f_min] == 0:
            live = [g for g, k in open_count.items() if k > 0]
            if not live:
                return None
            f_min = min(live)
            new_bound = int(np.floor(w * f_min + 1e-9))
            for g in range(bound + 1, new_bound + 1):
                for st in buckets.get(g, ()):
                    if st not in closed:
                        heapq.heappush(focal, (best[st], g, -st[1], next(tie), st[0], st[1]))
            bound = max(bound, new_bound)
    return None


@dataclasses.dataclass(frozen=True)
class Conflict:
    step: int
    i: int
    j: int
    vertex: bool  # the two moves end too close: split on vertex constraints at step + 1


def find_conflicts(rm: Roadmap, moves: np.ndarray) -> tuple[int, Conflict | None]:
    """Count conflicting (robot pair, step) entries in moves [N, T]; return the earliest."""
    n, horizon = moves.shape
    if n < 2 or horizon == 0:
        return 0, None
    iu, ju = np.triu_indices(n, 1)
    hit = rm.moves_conflict(moves[iu], moves[ju])  # [P, T]
    count = int(hit.sum())
    if not count:
        return 0, None
    pair, step = np.nonzero(hit)
    k = int(np.argmin(step * len(iu) + pair))
    p, t = int(pair[k]), int(step[k])
    i, j = int(iu[p]), int(ju[p])
    end_i, end_j = rm.move_to[moves[i, t]], rm.move_to[moves[j, t]]
    vertex = bool(np.linalg.norm(rm.positions[end_i] - rm.positions[end_j]) < rm.d_safe)
    return count, Conflict(t, i, j, vertex)


@dataclasses.dataclass
class _Node:
    constraints: list  # [N] Constraints
    paths: list  # [N] node paths
    cost: int
    num_conflicts: int
    conflict: Conflict | None


def _horizon(paths: list[list[int]]) -> int:
    return max(len(p) for p in paths) - 1


def _all_moves(rm: Roadmap, paths: list[list[int]], horizon: int) -> np.ndarray:
    return np.stack([path_moves(rm, p, horizon) for p in paths])


def cbs(
    rm: Roadmap,
    suboptimality: float = 1.5,
    time_limit: float = 10.0,
    max_nodes: int = 5000,
    max_time: int | None = None,
    low_level_w: float | None = None,
) -> list[list[int]]:
    """Conflict-free node paths [N][T_i + 1] from the roadmap's starts to its goals.

    Raises:
      SearchFailed: ``unreachable`` (a goal is cut off), ``cbs_timeout``, ``cbs_nodes`` or
        ``cbs_exhausted``.
    """
    t0 = time.perf_counter()
    n = len(rm.start_nodes)
    low_level_w = suboptimality if low_level_w is None else low_level_w
    hs = [bfs_distances(rm, int(g)) for g in rm.goal_nodes]
    for i in range(n):
        if not np.isfinite(hs[i][rm.start_nodes[i]]):
            raise SearchFailed("unreachable")
    if max_time is None:
        max_time = int(3 * max(h[s] for h, s in zip(hs, rm.start_nodes)) + 4 * n + 20)

    def plan(i: int, cons: Constraints, paths: list) -> list[int] | None:
        others = [p for k, p in enumerate(paths) if k != i and p is not None]
        # One step past the longest path, where everyone waits at their goals.
        horizon = max([len(p) for p in others] + [1])
        cat = conflict_table(rm, [path_moves(rm, p, horizon) for p in others]) if others else None
        return space_time_astar(rm, int(rm.start_nodes[i]), int(rm.goal_nodes[i]), hs[i], cons, cat, max_time,
                                low_level_w)

    def make_node(constraints, paths) -> _Node:
        horizon = max(_horizon(paths), 1)
        count, conflict = find_conflicts(rm, _all_moves(rm, paths, horizon))
        return _Node(constraints, paths, sum(len(p) - 1 for p in paths), count, conflict)

    cons0 = [Constraints() for _ in range(n)]
    paths0: list = [None] * n
    for i in range(n):
        paths0[i] = plan(i, cons0[i], paths0)
        if paths0[i] is None:
            raise SearchFailed("unreachable")
    root = make_node(cons0, paths0)
    open_list = [root]
    expanded = 0
    while open_list:
        if time.perf_counter() - t0 > time_limit:
            raise SearchFailed("cbs_timeout")
        if expanded >= max_nodes:
            raise SearchFailed("cbs_nodes")
        bound = suboptimality * min(nd.cost for nd in open_list)
        k = min((idx for idx, nd in enumerate(open_list) if nd.cost <= bound),
                key=lambda idx: (open_list[idx].num_conflicts, open_list[idx].cost))
        node = open_list.pop(k)
        if node.conflict is None:
            return node.paths
        expanded += 1
        c = node.conflict
        for agent in (c.i, c.j):
            moves = path_moves(rm, node.paths[agent], max(c.step + 1, len(node.paths[agent]) - 1))
            if c.vertex:
                new = node.constraints[agent].add_vertex(int(rm.move_to[moves[c.step]]), c.step + 1)
            else:
                new = node.constraints[agent].add_move(int(moves[c.step]), c.step)
            constraints = list(node.constraints)
            constraints[agent] = new
            paths = list(node.paths)
            paths[agent] = plan(agent, new, paths)
            if paths[agent] is not None:
                open_list.append(make_node(constraints, paths))
    raise SearchFailed("cbs_exhausted")


def prioritized(rm: Roadmap, time_limit: float = 10.0, orders: int = 16, seed: int = 0,
                max_time: int | None = None) -> list[list[int]]:
    """Conflict-free node paths [N][T_i + 1] by prioritized planning, the fallback where CBS gives up.

    The robots are planned one at a time, each by space-time A* barred from every move that
    conflicts with a move of a robot planned before it (those stay parked at their goals
    once there). It is incomplete, as a robot may find its way cut by one planned earlier,
    but its cost grows with the robots, not with the conflict tree that makes CBS time out on
    crowded maps. Orders tried: the farthest robot first, then random ones (``seed``).

    Raises:
      SearchFailed: ``unreachable``, ``prioritized_timeout`` or ``prioritized_failed``.
    """
    t0 = time.perf_counter()
    n = len(rm.start_nodes)
    hs = [bfs_distances(rm, int(g)) for g in rm.goal_nodes]
    dist = np.array([h[s] for h, s in zip(hs, rm.start_nodes)])
    if not np.all(np.isfinite(dist)):
        raise SearchFailed("unreachable")
    if max_time is None:
        max_time = int(3 * dist.max() + 4 * n + 20)
    rng = np.random.default_rng(seed)
    for k in range(orders):
        if time.perf_counter() - t0 > time_limit:
            raise SearchFailed("prioritized_timeout")
        order = np.argsort(-dist, kind="stable") if k == 0 else rng.permutation(n)
        banned: set = set()  # (move, t) taken by a robot planned earlier, or conflicting with one
        paths: list = [None] * n
        for i in order:
            path = space_time_astar(rm, int(rm.start_nodes[i]), int(rm.goal_nodes[i]), hs[i],
                                    Constraints(move=frozenset(banned)), None, max_time)
            if path is None:
                break
            paths[i] = path
            for t, m in enumerate(path_moves(rm, path, max_time + 1)):
                banned.update((int(c), t) for c in rm.conflicting(int(m)))
        else:
            return paths
    raise SearchFailed("prioritized_failed")
