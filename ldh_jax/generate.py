"""Generator of the paper's maps: 8 x 8 m, 1 m obstacle cells, N robots at rest.

``round(density * cells)`` cells are obstacles. Starts and goals are centres of distinct
free cells of the largest 4-connected free region (diagonal gaps are too narrow for a
disc), so every robot can reach its goal and robots are at least 1 m apart at the start
and at the goal; each robot's start cell differs from its goal cell (>= 1 m away).

``python -m ldh_jax.generate --robots 8 --density 0.2 --count 100 --seed 0 --out DIR``
"""

from __future__ import annotations

import argparse
import os
import sys
from collections import deque

import numpy as np

from ldh_jax.errors import InputError, cli_main
from ldh_jax.problem import Instance, save_instance
from ldh_jax.robots import DEFAULT_GOAL_RADIUS, ROBOT_TYPES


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


def generate_instance(
    rng: np.random.Generator,
    num_robots: int,
    density: float,
    size: int = 8,
    robot_type: str = "double_integrator",
    name: str = "map",
    max_tries: int = 100,
) -> Instance:
    """One random map; raises ValueError when the density leaves too little free space."""
    if robot_type not in ROBOT_TYPES:
        raise ValueError(f"unknown robot type {robot_type!r}")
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
        ys, xs = np.nonzero(occ)
        lo = np.stack([xs, ys], axis=1).astype(float)
        return Instance(
            workspace_min=np.zeros(2),
            workspace_max=np.full(2, float(size)),
            box_lo=lo.reshape(-1, 2),
            box_hi=(lo + 1.0).reshape(-1, 2),
            starts=starts,
            goals=goal_states,
            robot_types=(robot_type,) * num_robots,
            radius=np.full(num_robots, rt.radius),
            max_velocity=np.full(num_robots, rt.max_velocity),
            max_acceleration=np.full(num_robots, rt.max_acceleration),
            goal_radius=DEFAULT_GOAL_RADIUS,
            name=name,
        )
    raise ValueError(f"could not place {num_robots} robots at density {density} in {max_tries} tries")


# Map streams. Training data (train.data, train.distance's rollouts) draws from TRAIN_SEED; evaluations
# (experiments.evaluate, experiments.sweep, the closed-loop tables, the pretrained-head tests) from EVAL_SEED,
# so no evaluated map was seen in training.
TRAIN_SEED = 0
EVAL_SEED = 7919
VALIDATION_SEED = EVAL_SEED + 2  # choosing between heads (EVAL_SEED + 1: train.distance's held-out rollouts)


def map_name(num_robots: int, density: float, seed: int, index: int) -> str:
    return f"n{num_robots}_d{int(round(density * 100)):02d}_s{seed}_{index:04d}"


def generate_maps(num_robots: int, density: float, count: int, seed: int, robot_type="double_integrator"):
    """``count`` maps; map k depends only on (seed, N, density, k), not on ``count``."""
    out = []
    for k in range(count):
        rng = np.random.default_rng([seed, num_robots, int(round(density * 1000)), k])
        out.append(generate_instance(rng, num_robots, density, robot_type=robot_type,
                                     name=map_name(num_robots, density, seed, k)))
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
    ap.add_argument("--out", required=True, help="output folder")
    args = ap.parse_args(argv)
    for n in args.robots:
        for d in args.density:
            if not 0 <= d < 1:
                raise InputError(None, "--density", f"must be in [0, 1), got {d}")
            for inst in generate_maps(n, d, args.count, args.seed, args.robot_type):
                save_instance(inst, os.path.join(args.out, inst.name + ".yaml"))
            print(f"wrote {args.count} maps with {n} robots at density {d} to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
