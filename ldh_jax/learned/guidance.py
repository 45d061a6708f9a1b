"""Geodesic guidance: each robot steers toward a waypoint on its own shortest path home.

The steer head sees obstacles only within its sensing radius, so where a wall stands
between a robot and its goal it pushes into the wall and stays (a local minimum of the
closed loop; on 20% maps this, not robots blocking each other, is most of what the policy
fails on). With guidance the head's goal input is a *waypoint* instead of the goal:

* **Fields** (host, once per map): for each robot, the cost-to-go to its goal over a grid
  of square cells of ``cell`` metres covering the workspace, 8-connected, through the
  cells whose centres clear every box and wall by the robot's radius (Dijkstra,
  :func:`scipy.sparse.csgraph.dijkstra`). It ignores the other robots, so each robot's field is
  its own; but it is built from every box on the map, far beyond the head's sensing radius:
  the guidance gives each robot global knowledge of the map (not of the other robots).
* **Waypoints** (in the jitted step): from the robot's cell, ``lookahead`` steps of steepest
  descent on its field; the waypoint is that cell's centre, at rest. Within ``lookahead``
  cells of path from its goal, or off the grid's free cells, the robot steers toward its
  goal itself, so arrival is the head's own.

Only the goal input changes: the observation of neighbours and obstacles, the safety layer
and every exact check are the same. The paper's variants do not use it.
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from ldh_jax.instances.problem import Problem

_OFFSETS = np.array([(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)], np.int32)  # [9, 2]; (0, 0) is 4


@dataclasses.dataclass(frozen=True)
class GuidanceConfig:
    cell: float = 0.1  # grid cell side [m] (the workspace's longer side in whole cells: 80 on the 8 m maps)
    lookahead: int = 10  # descent steps from the robot's cell to its waypoint (1 m at 0.1 m cells)
    max_cells: int = 400  # at most this many cells per side (a coarser grid on workspaces over 40 m)

    def __post_init__(self):
        if not self.cell > 0 or self.lookahead < 1 or self.max_cells < 2:
            raise ValueError(f"guidance needs cell > 0, lookahead >= 1 and max_cells >= 2, got {self.cell}, "
                             f"{self.lookahead}, {self.max_cells}")

    def cells(self, side: float) -> int:
        """Grid cells per side over a workspace whose longer side is ``side`` metres."""
        return int(min(self.max_cells, max(2, math.ceil(side / self.cell - 1e-9))))


def _free_cells(centres: np.ndarray, lo, hi, box_lo, box_hi, radius: float) -> np.ndarray:
    """[G*G] bool: cell centres inside the workspace by ``radius`` and at least ``radius`` from every box."""
    free = np.all((centres >= lo + radius) & (centres <= hi - radius), axis=-1)
    for a, b in zip(box_lo, box_hi):
        free &= np.linalg.norm(centres - np.clip(centres, a, b), axis=-1) > radius
    return free


def _graph(free: np.ndarray, g: int, h: float):
    from scipy.sparse import csr_matrix

    idx = np.arange(g * g).reshape(g, g)
    rows, cols, w = [], [], []
    for da, db in _OFFSETS:
        if da == db == 0:
            continue
        a0, a1, b0, b1 = max(0, -da), g - max(0, da), max(0, -db), g - max(0, db)
        s, t = idx[a0:a1, b0:b1].ravel(), idx[a0 + da:a1 + da, b0 + db:b1 + db].ravel()
        ok = free[s] & free[t]
        rows.append(s[ok])
        cols.append(t[ok])
        w.append(np.full(int(ok.sum()), h * float(np.hypot(da, db))))
    return csr_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(g * g, g * g))


def map_fields(problem: Problem, cfg: GuidanceConfig) -> tuple[np.ndarray, float]:
    """One unbatched problem's fields [N, G, G] (metres; inf where a cell is not free) and its cell size."""
    from scipy.sparse.csgraph import dijkstra

    lo, hi = np.asarray(problem.workspace_min, np.float64), np.asarray(problem.workspace_max, np.float64)
    g = cfg.cells(float(np.max(hi - lo)))
    h = float(np.max(hi - lo)) / g
    c = lo + (np.arange(g) + 0.5)[:, None] * h  # [G, 2]: centres along each axis
    centres = np.stack(np.meshgrid(c[:, 0], c[:, 1], indexing="ij"), -1).reshape(-1, 2)
    mask = np.asarray(problem.box_mask)
    box_lo, box_hi = np.asarray(problem.box_lo)[mask], np.asarray(problem.box_hi)[mask]
    goals, radii = np.asarray(problem.goal), np.asarray(problem.radius)
    out = np.full((goals.shape[0], g, g), np.inf, np.float32)
    for r in np.unique(radii):  # one graph per radius; all of its robots' searches in one call
        robots = np.flatnonzero(radii == r)
        free = _free_cells(centres, lo, hi, box_lo, box_hi, float(r))
        if not free.any():
            continue
        graph = _graph(free, g, h)
        # Each goal's cell, or the free cell nearest the goal where that one is not free.
        d = np.linalg.norm(centres[None] - goals[robots, None, :2], axis=-1)  # [R, G*G]
        src = np.argmin(np.where(free[None], d, np.inf), axis=1)
        dist = dijkstra(graph, indices=src) + d[np.arange(len(robots)), src][:, None]
        out[robots] = np.where(free[None], dist, np.inf).reshape(len(robots), g, g)
    return out, h


def with_fields(problems: Problem, cfg: GuidanceConfig) -> Problem:
    """Batched ``problems`` [B, ...] with their guidance fields ``guide`` [B, N, G, G] and ``guide_cell`` [B]."""
    return timed_fields(problems, cfg)[0]


def timed_fields(problems: Problem, cfg: GuidanceConfig) -> tuple[Problem, np.ndarray]:
    """:func:`with_fields` and the seconds each map's fields took [B] (host work: a map's time charges them)."""
    host = jax.device_get(problems)
    b = host.start.shape[0]
    fields, cells, seconds = [], [], np.zeros(b)
    for k in range(b):
        t0 = time.perf_counter()
        f, h = map_fields(jax.tree.map(lambda a: a[k], host), cfg)
        seconds[k] = time.perf_counter() - t0
        fields.append(f)
        cells.append(h)
    # Host arrays: placed with the rest.
    return problems.replace(guide=np.stack(fields), guide_cell=np.asarray(cells, np.float32)), seconds


def _cell(p: jax.Array, problem: Problem) -> jax.Array:
    g = problem.guide.shape[-1]
    return jnp.clip(jnp.floor((p - problem.workspace_min) / problem.guide_cell).astype(jnp.int32), 0, g - 1)


def _value(field: jax.Array, cell: jax.Array) -> jax.Array:
    return field[cell[0], cell[1]]


def _neighbours(cell: jax.Array, g: int) -> jax.Array:
    return jnp.clip(cell[None] + jnp.asarray(_OFFSETS), 0, g - 1)  # [9, 2]


def _start_cell(field: jax.Array, cell: jax.Array) -> jax.Array:
    """The robot's cell, or its best free neighbour where its own cell is not free (a robot near a wall)."""
    nb = _neighbours(cell, field.shape[-1])
    vals = jax.vmap(lambda c: _value(field, c))(nb)
    return jnp.where(jnp.isfinite(_value(field, cell)), cell, nb[jnp.argmin(vals)])


def robot_cost_to_go(x: jax.Array, problem: Problem) -> jax.Array:
    """Each robot's field value at its cell (its best neighbour's where the cell is not free): [N] metres."""
    cells = jax.vmap(lambda p: _cell(p, problem))(x[:, :2])
    return jax.vmap(lambda f, c: _value(f, _start_cell(f, c)))(problem.guide, cells)


def waypoints(x: jax.Array, goal: jax.Array, problem: Problem, cfg: GuidanceConfig) -> jax.Array:
    """The guided goal input: x, goal [N, 4] -> [N, 4] (waypoints at rest, or the goal itself)."""
    g = problem.guide.shape[-1]

    def one(field, p, gi):
        start = _start_cell(field, _cell(p, problem))

        def down(c, _):
            nb = _neighbours(c, g)
            vals = jax.vmap(lambda n: _value(field, n))(nb)
            return nb[jnp.argmin(vals)], None  # ties: the first in _OFFSETS order; (0, 0) stays at a minimum

        end, _ = jax.lax.scan(down, start, None, length=cfg.lookahead)
        here = _value(field, start)
        home = ~jnp.isfinite(here) | (here <= cfg.lookahead * problem.guide_cell)
        wp = problem.workspace_min + (end.astype(x.dtype) + 0.5) * problem.guide_cell
        return jnp.where(home, gi, jnp.concatenate([wp, jnp.zeros(2, x.dtype)]))

    return jax.vmap(one)(problem.guide, x[:, :2], goal)
