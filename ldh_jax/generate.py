"""Generator of random maps: the paper's 1 m obstacle cells, or random boxes like db-CBS's, N robots at rest.

Obstacles (``--obstacles``):

* ``cells`` (the paper's, the default): ``round(density * size^2)`` of the 1 m cells of a
  ``size`` x ``size`` m workspace (8 m, the paper's; 16 m for the 128-robot maps);
* ``boxes`` (db-CBS's ``gen_random_example``): axis-aligned boxes of random size (each side
  drawn from N(0.5 m, 0.5 m), at least 0.1 m) at random places, not overlapping, until they
  cover ``density`` of a ``size`` x ``size`` m workspace (default 5 m, db-CBS's examples).

Two placements of the starts and goals, in the largest connected free region (the cells'
4-connected region, or for boxes the largest component of a 5 cm grid of points whose disc
clears every box and wall), so that every robot can reach its goal:

* ``cells`` (the paper's, the default): centres of distinct lattice cells of that region, 1 m
  cells (the paper's, robots at least 1 m apart) or, where a team needs more places than
  there are free cells (64 robots on the 8 m maps), cells of 1/2, 1/3, ... m; each robot's
  start cell differs from its goal cell;
* ``free`` (instances as users bring them): uniform over the region's free space, each disc at
  least ``clearance`` (default 2 cm) clear of every box and wall, the discs at least ``gap``
  (default 0.15 m) apart at the start and at the goal (two robots may share a cell), and each
  goal at least 1 m from its start. A point of a region cell whose disc clears the boxes
  reaches the cell's centre in a straight line (the distance to each box is convex along it).

Robots are of one type, or of several (``--robot-type A B C``: robot i takes the i-th type,
cyclically), each placed by its own radius. Each instance's ``meta`` block names its
obstacles, placement, density, size and seed.

``python -m ldh_jax.generate --robots 8 --density 0.2 --count 100 --seed 0 [--placement free]
[--obstacles boxes --size 5] --out DIR``
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from collections import deque
from typing import Sequence

import numpy as np

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.instances.problem import Instance, save_instance
from ldh_jax.instances.robots import DEFAULT_GOAL_RADIUS, ROBOT_TYPES


def largest_free_region(occupied: np.ndarray) -> np.ndarray:
    """Boolean mask [H, W] of the largest 4-connected region of free cells."""
    h, w = occupied.shape
    label = np.full((h, w), -1, int)
    sizes = []
    for sy in range(h):
        for sx in range(w):
            if occupied[sy, sx] or label[sy, sx] >= 0:
                continue
            lab, count = len(sizes), 0
            queue = deque([(sy, sx)])
            label[sy, sx] = lab
            while queue:
                y, x = queue.popleft()
                count += 1
                for dy, dx in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                    ny, nx = y + dy, x + dx
                    if 0 <= ny < h and 0 <= nx < w and not occupied[ny, nx] and label[ny, nx] < 0:
                        label[ny, nx] = lab
                        queue.append((ny, nx))
            sizes.append(count)
    if not sizes:
        return np.zeros_like(occupied)
    return label == int(np.argmax(sizes))


PLACEMENTS = ("cells", "free")
OBSTACLES = ("cells", "boxes")
DEFAULT_SIZE = {"cells": 8, "boxes": 5.0}  # workspace side [m]: the paper's maps, db-CBS's random-box examples
CLEARANCE = 0.02  # free placement: each disc at least this far from every box and wall [m]
GAP = 0.15  # free placement: discs at least this far apart, surface to surface [m]
MIN_TRAVEL = 1.0  # free placement: each goal at least this far from its start [m]
BOX_GRID = 0.05  # random-box maps: pitch of the grid whose free points decide connectivity [m]
MAX_SUBDIVISION = 4  # cells placement: lattice cells of 1, 1/2, ..., 1/4 m


def _box_distance(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance from point p [2] to each box [M, 2] (0 inside)."""
    return np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=-1)


def _clear(points: np.ndarray, lo: np.ndarray, hi: np.ndarray, size: float, reach: float) -> np.ndarray:
    """[K] bool: points [K, 2] at least ``reach`` from every box and wall."""
    ok = np.all((points >= reach) & (points <= size - reach), axis=-1)
    for a, b in zip(lo, hi):
        ok &= np.linalg.norm(np.maximum(np.maximum(a - points, points - b), 0.0), axis=-1) >= reach
    return ok


def free_points(rng: np.random.Generator, region: np.ndarray, lo: np.ndarray, hi: np.ndarray, size: float,
                radius, count: int, clearance: float = CLEARANCE, gap: float = GAP,
                away_from: np.ndarray | None = None, min_travel: float = MIN_TRAVEL,
                attempts: int = 2000, cell: float = 1.0) -> np.ndarray | None:
    """``count`` points [count, 2] uniform over the free space of the region's cells (lower corners [K, 2], x, y,
    sides ``cell``).

    Each disc (``radius``: one radius or one per point) clears every box and wall by ``clearance`` and the other
    discs by ``gap``; point i is at least ``min_travel`` from ``away_from[i]`` when given. None when a point finds
    no place in ``attempts`` draws.
    """
    radii = np.broadcast_to(np.asarray(radius, float), (count,))
    points: list[np.ndarray] = []
    for i in range(count):
        reach = radii[i] + clearance
        for _ in range(attempts):
            p = region[rng.integers(len(region))] + cell * rng.random(2)  # uniform in a uniform cell: uniform in the region
            if np.any(p < reach) or np.any(p > size - reach):
                continue
            if len(lo) and _box_distance(p, lo, hi).min() < reach:
                continue
            if points and np.min(np.linalg.norm(np.asarray(points) - p, axis=-1) - radii[:len(points)]) < radii[i] + gap:
                continue
            if away_from is not None and np.linalg.norm(p - away_from[i]) < min_travel:
                continue
            points.append(p)
            break
        else:
            return None
    return np.asarray(points)


def random_boxes(rng: np.random.Generator, density: float, size: float, attempts: int = 20_000) -> np.ndarray:
    """db-CBS-style boxes covering ``density`` of a ``size`` x ``size`` workspace: corners [M, 2, 2] (lo, hi)."""
    boxes: list[tuple[np.ndarray, np.ndarray]] = []
    filled, target = 0.0, density * size * size
    for _ in range(attempts):
        if filled >= target:
            break
        side = rng.normal([0.5, 0.5], 0.5)
        if np.any(side < 0.1) or np.any(side > size / 2):
            continue
        centre = rng.uniform(side / 2, size - side / 2)
        lo, hi = centre - side / 2, centre + side / 2
        if any(np.all(lo < b_hi) and np.all(b_lo < hi) for b_lo, b_hi in boxes):
            continue
        boxes.append((lo, hi))
        filled += float(np.prod(side))
    else:
        raise ValueError(f"could not place boxes covering {density:g} of a {size:g} m workspace")
    return np.asarray(boxes, float).reshape(-1, 2, 2)


def box_region(lo: np.ndarray, hi: np.ndarray, size: float, radius: float, clearance: float) -> np.ndarray:
    """Lower corners [K, 2] of the grid cells (pitch BOX_GRID) in the largest 4-connected component of the
    cells whose centre's disc of ``radius`` clears every box and wall by ``clearance`` plus half a cell (so the
    disc moves between neighbouring centres clear of everything)."""
    from scipy import ndimage

    g = int(round(size / BOX_GRID))
    c = (np.arange(g) + 0.5) * (size / g)
    centres = np.stack(np.meshgrid(c, c, indexing="ij"), -1).reshape(-1, 2)  # [x index, y index]
    free = _clear(centres, lo, hi, size, radius + clearance + 0.5 * size / g).reshape(g, g)
    labels, count = ndimage.label(free)
    if count == 0:
        return np.zeros((0, 2))
    biggest = 1 + int(np.argmax(ndimage.sum(free, labels, index=np.arange(1, count + 1))))
    return np.argwhere(labels == biggest) * (size / g)


def _lattice(region_cells: np.ndarray, cell: float, k: int) -> np.ndarray:
    """Centres [K * k^2, 2] of the k x k sub-cells of each region cell (lower corners [K, 2], side ``cell``)."""
    sub = (np.stack(np.meshgrid(np.arange(k), np.arange(k), indexing="ij"), -1).reshape(-1, 2) + 0.5) * (cell / k)
    return (region_cells[:, None, :] + sub[None]).reshape(-1, 2)


def generate_instance(
    rng: np.random.Generator,
    num_robots: int,
    density: float,
    size: float | None = None,
    robot_type: str | Sequence[str] = "double_integrator",
    name: str = "map",
    max_tries: int = 100,
    placement: str = "cells",
    clearance: float = CLEARANCE,
    gap: float = GAP,
    obstacles: str = "cells",
    robot_ranges=None,
) -> Instance:
    """One random map; raises ValueError when the density leaves too little free space.

    ``robot_type``: one type for every robot, or a sequence that robot i takes the i-th of, cyclically.
    ``robot_ranges``: ((r_lo, r_hi), (v_lo, v_hi), (a_lo, a_hi)): every robot a type of its own instead, its
    radius, v_max and a_max drawn uniformly from them (the heads' training robots, :data:`RANDOM_ROBOTS`).
    """
    types = (robot_type,) if isinstance(robot_type, str) else tuple(robot_type)
    for t in types:
        if t not in ROBOT_TYPES:
            raise ValueError(f"unknown robot type {t!r} (known: {', '.join(ROBOT_TYPES)})")
    drawn = None
    if robot_ranges is not None:
        (r0, r1), (v0, v1), (a0, a1) = robot_ranges
        drawn = np.round(np.stack([rng.uniform(r0, r1, num_robots), rng.uniform(v0, v1, num_robots),
                                   rng.uniform(a0, a1, num_robots)], axis=-1), 3)  # [N, 3], as the file writes them
    if placement not in PLACEMENTS:
        raise ValueError(f"unknown placement {placement!r} (known: {', '.join(PLACEMENTS)})")
    if obstacles not in OBSTACLES:
        raise ValueError(f"unknown obstacles {obstacles!r} (known: {', '.join(OBSTACLES)})")
    if num_robots < 1:
        raise ValueError("num_robots must be >= 1")
    size = DEFAULT_SIZE[obstacles] if size is None else size
    if obstacles == "cells" and float(size) != int(size):
        raise ValueError(f"cell maps need a whole number of 1 m cells per side, got size {size}")
    if drawn is None:
        team = tuple(types[i % len(types)] for i in range(num_robots))
        params = np.array([[ROBOT_TYPES[t].radius, ROBOT_TYPES[t].max_velocity, ROBOT_TYPES[t].max_acceleration]
                           for t in team])
    else:
        team, params = tuple(f"robot{i}" for i in range(num_robots)), drawn
    radii = params[:, 0]
    for _ in range(max_tries):
        if obstacles == "cells":
            lo, region, cell = _cell_obstacles(rng, density, int(size))
        else:
            corners = random_boxes(rng, density, size)
            lo, cell = corners[:, 0], size / int(round(size / BOX_GRID))
            region = box_region(lo, corners[:, 1], size, float(radii.max()), clearance)
        hi = lo + 1.0 if obstacles == "cells" else corners[:, 1]
        meta = {"obstacles": obstacles, "size": float(size)} if (obstacles, size) != ("cells", 8) else {}
        if placement == "free":
            starts = free_points(rng, region, lo, hi, size, radii, num_robots, clearance, gap, cell=cell)
            goals = None if starts is None else free_points(rng, region, lo, hi, size, radii, num_robots,
                                                             clearance, gap, away_from=starts, cell=cell)
            if goals is None:
                continue
            at_rest = np.zeros((num_robots, 2))
            return _instance(lo, hi, size, np.hstack([starts, at_rest]), np.hstack([goals, at_rest]), team, params,
                             name, {"placement": "free", "clearance": float(clearance), "gap": float(gap), **meta},
                             drawn is not None)
        first = 1
        if obstacles == "cells":
            # Sub-cells only where the free cells could never hold the team; otherwise redraw the obstacles
            # as the paper's maps always have (their streams stay as they were).
            free_cells = int(size) ** 2 - int(round(density * int(size) ** 2))
            first = next((k for k in range(1, MAX_SUBDIVISION + 1) if k * k * free_cells >= num_robots + 1),
                         MAX_SUBDIVISION)
        points = _cell_places(region, lo, hi, size, cell, obstacles, num_robots, float(radii.max()), clearance,
                              first, first if obstacles == "cells" else MAX_SUBDIVISION)
        if points is None:
            continue
        start_idx = rng.choice(len(points), num_robots, replace=False)
        goal_idx = rng.permutation(len(points))
        # Goals: distinct cells, each different from its own robot's start cell.
        goals, used = [], set()
        for i in range(num_robots):
            pick = next((g for g in goal_idx if g not in used and g != start_idx[i]), None)
            if pick is None:
                break
            used.add(pick)
            goals.append(pick)
        if len(goals) < num_robots:
            continue
        at_rest = np.zeros((num_robots, 2))
        starts, goal_states = np.hstack([points[start_idx], at_rest]), np.hstack([points[goals], at_rest])
        return _instance(lo, hi, size, starts, goal_states, team, params, name, {"placement": "cells", **meta},
                         drawn is not None)
    raise ValueError(f"could not place {num_robots} robots at density {density} in {max_tries} tries")


def _cell_obstacles(rng: np.random.Generator, density: float, size: int):
    """The paper's obstacle cells: (box lower corners [M, 2], the largest region's cells' corners [K, 2], 1 m)."""
    cells = size * size
    n_obs = int(round(density * cells))
    occ = np.zeros(cells, bool)
    occ[rng.choice(cells, n_obs, replace=False)] = True
    occ = occ.reshape(size, size)  # [y, x]
    free = np.argwhere(largest_free_region(occ))  # rows (y, x)
    ys, xs = np.nonzero(occ)
    lo = np.stack([xs, ys], axis=1).astype(float).reshape(-1, 2)
    return lo, free[:, ::-1].astype(float), 1.0


def _cell_places(region, lo, hi, size, cell, obstacles, num_robots, radius, clearance, first=1,
                 last=MAX_SUBDIVISION):
    """Cells placement's candidate points [K, 2] (x, y), in the region's order, or None when too few.

    Cell maps: the free cells' centres, or their sub-cells' where the team needs more places (1/k m cells,
    the least k in [first, last] that gives N + 1 of them). Box maps: centres of 1/k m lattice cells (k = 1, 2, ...) whose
    grid cell is in the region and whose disc clears every box and wall by ``clearance``.
    """
    for k in range(first, last + 1):
        pitch = 1.0 / k
        if pitch < 2 * radius + clearance or 0.5 * pitch < radius + clearance * (k > 1):
            return None  # sub-cells too small for the discs
        if obstacles == "cells":
            points = _lattice(region, cell, k)
        else:
            g = int(round(size / pitch))
            c = (np.arange(g) + 0.5) * pitch
            points = np.stack(np.meshgrid(c, c, indexing="xy"), -1).reshape(-1, 2)
            inside = {tuple(v) for v in np.floor(region / cell + 0.5).astype(int).tolist()}
            keep = np.array([tuple(v) in inside for v in np.floor(points / cell).astype(int).tolist()], bool)
            points = points[keep & _clear(points, lo, hi, size, radius + clearance)]
        if len(points) >= num_robots + 1:
            return points
    return None


def _instance(lo: np.ndarray, hi: np.ndarray, size: float, starts: np.ndarray, goals: np.ndarray,
              team: tuple[str, ...], params: np.ndarray, name: str, meta: dict, own_types: bool = False) -> Instance:
    """``params`` [N, 3]: each robot's radius, v_max, a_max; ``own_types``: every robot a type of its own,
    written under the file's ``parameters``."""
    n = len(starts)
    parameters = ({t: {"robot_radius": float(p[0]), "max_velocity": float(p[1]), "max_acceleration": float(p[2])}
                   for t, p in zip(team, params)} if own_types else {})
    return Instance(
        workspace_min=np.zeros(2),
        workspace_max=np.full(2, float(size)),
        box_lo=np.asarray(lo, float).reshape(-1, 2),
        box_hi=np.asarray(hi, float).reshape(-1, 2),
        starts=starts,
        goals=goals,
        robot_types=team,
        radius=params[:, 0].reshape(n),
        max_velocity=params[:, 1].reshape(n),
        max_acceleration=params[:, 2].reshape(n),
        goal_radius=DEFAULT_GOAL_RADIUS,
        name=name,
        parameters=parameters,
        meta={"generator": "ldh_jax.generate", **meta, **({"robots": "random"} if own_types else {})},
    )


# Map streams. Training data (train.data, train.distance's rollouts) draws from TRAIN_SEED; evaluations
# (experiments.evaluate, experiments.sweep, the closed-loop tables, the pretrained-head tests) from EVAL_SEED,
# so no evaluated map was seen in training.
TRAIN_SEED = 0
EVAL_SEED = 7919
VALIDATION_SEED = EVAL_SEED + 2  # choosing between heads (EVAL_SEED + 1: train.distance's held-out rollouts)


def map_name(num_robots: int, density: float, seed: int, index: int, placement: str = "cells",
             obstacles: str = "cells", size: float | None = None) -> str:
    """``n8_d20_s7919_0003`` (the paper's maps); ``_free_`` before the index for free placement, ``b`` for
    ``d`` with random boxes, ``_w16`` after the density for a workspace other than its default."""
    tag = "" if placement == "cells" else f"{placement}_"
    kind = "d" if obstacles == "cells" else "b"
    size = DEFAULT_SIZE[obstacles] if size is None else size
    width = "" if float(size) == float(DEFAULT_SIZE[obstacles]) else f"_w{size:g}"
    return f"n{num_robots}_{kind}{int(round(density * 100)):02d}{width}_s{seed}_{tag}{index:04d}"


# The robots the heads are to be trained on: radius [m], v_max [m/s], a_max [m/s^2], each uniform in its range.
RANDOM_ROBOTS = ((0.1, 0.2), (0.5, 1.0), (0.5, 2.0))


def generate_maps(num_robots: int, density: float, count: int, seed: int, robot_type="double_integrator",
                  placement: str = "cells", clearance: float = CLEARANCE, gap: float = GAP, obstacles: str = "cells",
                  size: float | None = None, robot_ranges=None):
    """``count`` maps; map k depends only on (seed, N, density, placement, obstacles, size, k), not on ``count``.

    The paper's maps (cells on 8 m) keep the streams (and names) they always had; free placement,
    random boxes and other sizes draw from streams of their own.
    """
    size = DEFAULT_SIZE[obstacles] if size is None else size
    extra = [] if (obstacles, float(size)) == ("cells", 8.0) else [2 if obstacles == "boxes" else 3,
                                                                    int(round(float(size) * 100))]
    extra += [] if robot_ranges is None else [4]  # random robots: streams of their own
    out = []
    for k in range(count):
        key = [seed, num_robots, int(round(density * 1000)), k] + ([] if placement == "cells" else [1]) + extra
        name = map_name(num_robots, density, seed, k, placement, obstacles, size)
        if robot_ranges is not None:
            name = name.replace(f"_s{seed}_", f"_s{seed}_rr_", 1)
        inst = generate_instance(np.random.default_rng(key), num_robots, density, size, robot_type=robot_type,
                                 name=name, placement=placement, clearance=clearance, gap=gap, obstacles=obstacles,
                                 robot_ranges=robot_ranges)
        out.append(dataclasses.replace(inst, meta={**inst.meta, "density": float(density), "seed": int(seed)}))
    return out


@cli_main(ValueError)
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ldh_jax.generate",
                                 description="Generate random maps: the paper's obstacle cells or db-CBS-style boxes.")
    ap.add_argument("--robots", type=int, nargs="+", default=[4],
                    help="robot counts (one set of maps per count and density)")
    ap.add_argument("--density", type=float, nargs="+", default=[0.1],
                    help="obstacle densities (share of the 1 m cells, or of the area the boxes cover)")
    ap.add_argument("--obstacles", default="cells", choices=OBSTACLES,
                    help="the paper's 1 m obstacle cells, or boxes of random size and place (db-CBS's generator)")
    ap.add_argument("--size", type=float, default=None,
                    help="workspace side [m] (default: 8 for cells, the paper's; 5 for boxes, db-CBS's examples); "
                         "cells need a whole number")
    ap.add_argument("--count", type=int, default=10, help="maps per (robot count, density)")
    ap.add_argument("--seed", type=int, default=0,
                    help="random seed of the maps (evaluation: 7919, held out from training; validation: 7921)")
    ap.add_argument("--robot-type", nargs="+", default=["double_integrator"], choices=sorted(ROBOT_TYPES),
                    help="robot types: one for every robot, or several that robot i takes the i-th of, cyclically")
    ap.add_argument("--random-robots", action="store_true",
                    help="every robot a type of its own, its radius, v_max and a_max drawn uniformly from "
                         f"{RANDOM_ROBOTS} (the heads' training robots)")
    ap.add_argument("--placement", default="cells", choices=PLACEMENTS,
                    help="starts and goals at free-cell centres (the paper's) or anywhere in free space")
    ap.add_argument("--clearance", type=float, default=CLEARANCE,
                    help="free placement: least gap between a robot's disc and any box or wall [m]")
    ap.add_argument("--gap", type=float, default=GAP, help="free placement: least gap between two robots' discs [m]")
    ap.add_argument("--out", metavar="DIR", required=True, help="output folder")
    args = ap.parse_args(argv)
    if args.clearance < 0 or args.gap < 0:
        raise InputError(None, "--clearance/--gap", "must be >= 0")
    if args.size is not None and (args.size <= 0 or (args.obstacles == "cells" and args.size != int(args.size))):
        raise InputError(None, "--size", f"must be positive (a whole number for cells), got {args.size:g}")
    types = args.robot_type[0] if len(args.robot_type) == 1 else tuple(args.robot_type)
    size = None if args.size is None else (int(args.size) if args.obstacles == "cells" else args.size)
    for n in args.robots:
        for d in args.density:
            if not 0 <= d < 1:
                raise InputError(None, "--density", f"must be in [0, 1), got {d}")
            for inst in generate_maps(n, d, args.count, args.seed, types, args.placement, args.clearance,
                                      args.gap, args.obstacles, size, RANDOM_ROBOTS if args.random_robots else None):
                save_instance(inst, os.path.join(args.out, inst.name + ".yaml"))
            print(f"wrote {args.count} maps with {n} robots at density {d} ({args.obstacles}, {args.placement} "
                  f"placement) to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
