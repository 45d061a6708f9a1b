"""Generator of the paper's maps: 8 x 8 m, 1 m obstacle cells, N robots at rest.

``round(density * cells)`` cells are obstacles. Two placements of the starts and goals:

* ``cells`` (the paper's, the default): centres of distinct free cells of the largest
  4-connected free region (diagonal gaps are too narrow for a disc), so every robot can
  reach its goal and robots are at least 1 m apart at the start and at the goal; each
  robot's start cell differs from its goal cell (>= 1 m away).
* ``free`` (instances as users bring them): uniform over the same region's free space, each
  disc at least ``clearance`` (default 2 cm) clear of every box and wall, the discs at least
  ``gap`` (default 0.15 m) apart at the start and at the goal (two robots may share a cell),
  and each goal at least 1 m from its start. A point of a region cell whose disc clears the
  boxes reaches the cell's centre in a straight line (the distance to each box is convex
  along it), so every robot can still reach its goal.

Each instance's ``meta`` block names its placement, density and seed.

``python -m ldh_jax.generate --robots 8 --density 0.2 --count 100 --seed 0 [--placement free] --out DIR``
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from collections import deque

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
CLEARANCE = 0.02  # free placement: each disc at least this far from every box and wall [m]
GAP = 0.15  # free placement: discs at least this far apart, surface to surface [m]
MIN_TRAVEL = 1.0  # free placement: each goal at least this far from its start [m]


def _box_distance(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance from point p [2] to each box [M, 2] (0 inside)."""
    return np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=-1)


def free_points(rng: np.random.Generator, region: np.ndarray, lo: np.ndarray, hi: np.ndarray, size: float,
                radius: float, count: int, clearance: float = CLEARANCE, gap: float = GAP,
                away_from: np.ndarray | None = None, min_travel: float = MIN_TRAVEL,
                attempts: int = 2000) -> np.ndarray | None:
    """``count`` points [count, 2] uniform over the free space of the region's cells [K, 2] (x, y).

    Each disc of ``radius`` clears every box and wall by ``clearance`` and the other discs by
    ``gap``; point i is at least ``min_travel`` from ``away_from[i]`` when given. None when a
    point finds no place in ``attempts`` draws.
    """
    reach = radius + clearance
    points: list[np.ndarray] = []
    for i in range(count):
        for _ in range(attempts):
            p = region[rng.integers(len(region))] + rng.random(2)  # uniform in a uniform cell: uniform in the region
            if np.any(p < reach) or np.any(p > size - reach):
                continue
            if len(lo) and _box_distance(p, lo, hi).min() < reach:
                continue
            if points and np.linalg.norm(np.asarray(points) - p, axis=-1).min() < 2 * radius + gap:
                continue
            if away_from is not None and np.linalg.norm(p - away_from[i]) < min_travel:
                continue
            points.append(p)
            break
        else:
            return None
    return np.asarray(points)


def generate_instance(
    rng: np.random.Generator,
    num_robots: int,
    density: float,
    size: int = 8,
    robot_type: str = "double_integrator",
    name: str = "map",
    max_tries: int = 100,
    placement: str = "cells",
    clearance: float = CLEARANCE,
    gap: float = GAP,
) -> Instance:
    """One random map; raises ValueError when the density leaves too little free space."""
    if robot_type not in ROBOT_TYPES:
        raise ValueError(f"unknown robot type {robot_type!r}")
    if placement not in PLACEMENTS:
        raise ValueError(f"unknown placement {placement!r} (known: {', '.join(PLACEMENTS)})")
    if num_robots < 1:
        raise ValueError("num_robots must be >= 1")
    rt = ROBOT_TYPES[robot_type]
    cells = size * size
    n_obs = int(round(density * cells))
    for _ in range(max_tries):
        occ = np.zeros(cells, bool)
        occ[rng.choice(cells, n_obs, replace=False)] = True
        occ = occ.reshape(size, size)  # [y, x]
        free = np.argwhere(largest_free_region(occ))  # rows (y, x)
        ys, xs = np.nonzero(occ)
        lo = np.stack([xs, ys], axis=1).astype(float).reshape(-1, 2)
        if placement == "free":
            region = free[:, ::-1].astype(float)  # (x, y) of each region cell's lower corner
            starts = free_points(rng, region, lo, lo + 1.0, size, rt.radius, num_robots, clearance, gap)
            goals = None if starts is None else free_points(rng, region, lo, lo + 1.0, size, rt.radius, num_robots,
                                                             clearance, gap, away_from=starts)
            if goals is None:
                continue
            at_rest = np.zeros((num_robots, 2))
            return _instance(lo, size, np.hstack([starts, at_rest]), np.hstack([goals, at_rest]), robot_type, name,
                             {"placement": "free", "clearance": float(clearance), "gap": float(gap)})
        if len(free) < num_robots + 1:
            continue
        start_idx = rng.choice(len(free), num_robots, replace=False)
        goal_idx = rng.permutation(len(free))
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
        centre = lambda k: free[k][::-1] + 0.5  # noqa: E731  (x, y) of the cell centre
        starts = np.array([[*centre(k), 0.0, 0.0] for k in start_idx])
        goal_states = np.array([[*centre(k), 0.0, 0.0] for k in goals])
        return _instance(lo, size, starts, goal_states, robot_type, name, {"placement": "cells"})
    raise ValueError(f"could not place {num_robots} robots at density {density} in {max_tries} tries")


def _instance(lo: np.ndarray, size: int, starts: np.ndarray, goals: np.ndarray, robot_type: str, name: str,
              meta: dict) -> Instance:
    rt, n = ROBOT_TYPES[robot_type], len(starts)
    return Instance(
        workspace_min=np.zeros(2),
        workspace_max=np.full(2, float(size)),
        box_lo=lo,
        box_hi=lo + 1.0,
        starts=starts,
        goals=goals,
        robot_types=(robot_type,) * n,
        radius=np.full(n, rt.radius),
        max_velocity=np.full(n, rt.max_velocity),
        max_acceleration=np.full(n, rt.max_acceleration),
        goal_radius=DEFAULT_GOAL_RADIUS,
        name=name,
        meta={"generator": "ldh_jax.generate", **meta},
    )


# Map streams. Training data (train.data, train.distance's rollouts) draws from TRAIN_SEED; evaluations
# (experiments.evaluate, experiments.sweep, the closed-loop tables, the pretrained-head tests) from EVAL_SEED,
# so no evaluated map was seen in training.
TRAIN_SEED = 0
EVAL_SEED = 7919
VALIDATION_SEED = EVAL_SEED + 2  # choosing between heads (EVAL_SEED + 1: train.distance's held-out rollouts)


def map_name(num_robots: int, density: float, seed: int, index: int, placement: str = "cells") -> str:
    tag = "" if placement == "cells" else f"{placement}_"
    return f"n{num_robots}_d{int(round(density * 100)):02d}_s{seed}_{tag}{index:04d}"


def generate_maps(num_robots: int, density: float, count: int, seed: int, robot_type="double_integrator",
                  placement: str = "cells", clearance: float = CLEARANCE, gap: float = GAP):
    """``count`` maps; map k depends only on (seed, N, density, placement, k), not on ``count``.

    The cell-centre maps keep the streams (and names) they always had; free placement draws
    from streams of its own.
    """
    out = []
    for k in range(count):
        key = [seed, num_robots, int(round(density * 1000)), k] + ([] if placement == "cells" else [1])
        inst = generate_instance(np.random.default_rng(key), num_robots, density, robot_type=robot_type,
                                 name=map_name(num_robots, density, seed, k, placement), placement=placement,
                                 clearance=clearance, gap=gap)
        out.append(dataclasses.replace(inst, meta={**inst.meta, "density": float(density), "seed": int(seed)}))
    return out


@cli_main(ValueError)
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ldh_jax.generate", description="Generate the paper's random maps.")
    ap.add_argument("--robots", type=int, nargs="+", default=[4],
                    help="robot counts (one set of maps per count and density)")
    ap.add_argument("--density", type=float, nargs="+", default=[0.1],
                    help="obstacle densities (share of the 1 m cells)")
    ap.add_argument("--count", type=int, default=10, help="maps per (robot count, density)")
    ap.add_argument("--seed", type=int, default=0,
                    help="random seed of the maps (evaluation: 7919, held out from training)")
    ap.add_argument("--robot-type", default="double_integrator", choices=sorted(ROBOT_TYPES),
                    help="robot type of every robot")
    ap.add_argument("--placement", default="cells", choices=PLACEMENTS,
                    help="starts and goals at free-cell centres (the paper's) or anywhere in free space")
    ap.add_argument("--clearance", type=float, default=CLEARANCE,
                    help="free placement: least gap between a robot's disc and any box or wall [m]")
    ap.add_argument("--gap", type=float, default=GAP, help="free placement: least gap between two robots' discs [m]")
    ap.add_argument("--out", metavar="DIR", required=True, help="output folder")
    args = ap.parse_args(argv)
    if args.clearance < 0 or args.gap < 0:
        raise InputError(None, "--clearance/--gap", "must be >= 0")
    for n in args.robots:
        for d in args.density:
            if not 0 <= d < 1:
                raise InputError(None, "--density", f"must be in [0, 1), got {d}")
            for inst in generate_maps(n, d, args.count, args.seed, args.robot_type, args.placement, args.clearance,
                                      args.gap):
                save_instance(inst, os.path.join(args.out, inst.name + ".yaml"))
            print(f"wrote {args.count} maps with {n} robots at density {d} ({args.placement} placement) to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
