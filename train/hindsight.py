"""Hindsight targets for the steer head: relabel expert samples with the expert's own later state.

``python -m train.hindsight --data DIR --out DIR2 [--tau 0.2 0.4 0.6] [--fraction 0.3]``

In the planner, H_s is asked to steer toward x_rand, a target whose velocity is random,
not toward a goal at rest. An expert sample (o^i(x_t, g), a_t) teaches only the second.
Its hindsight copy keeps the robot's scene and label, and replaces the goal part with the
expert's own state τ seconds later: [p^i(t+τ) − p^i(t), v^i(t+τ) − v^i(t)]. The expert
took a_t on its way to x^i(t+τ), so the pair is a demonstration of steering toward a
moving target (the paper's H_s input in the planner), at no extra expert cost.

Everything comes from the shards themselves: for each map and robot, the clean
(not DART-noisy) samples at times t and t + τ (the data's ``time`` extra; τ a multiple of
its sample period) give the later velocity directly, and the position change either from
the two goal parts (when neither was clipped to r_sense) or, for a robot farther than
r_sense from its goal, from a box seen in both observations (box centres are fixed and at
least 1 m apart, so a box moved by less than the step is the same box). Pairs with
neither are skipped. A random ``fraction`` of the pairs of each τ is kept, and copies
carry the source point's weight.

One output shard per input shard (atomic writes): a rerun skips finished shards, so an
interrupted run resumes. ``OUT/manifest.json`` records the settings and counts. Train on
both folders: ``python -m train.steer --data DIR DIR2 --out W``.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
from tqdm import tqdm

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.core.fileio import atomic_write_json
from ldh_jax.learned.observation import Observation
from train.shards import OBS_FIELDS, ROBOT_FIELDS, list_shards, read_shard, write_shard

CLIP_SLACK = 1e-3  # a goal part within this of r_sense may have been clipped
SAME_BOX = 0.5  # [m] a box's relative centre moves less than this between paired samples


def _box_shift(obs: Observation, ia: np.ndarray, ib: np.ndarray):
    """p(ib) − p(ia) [P, 2] from a box seen at both points, and whether one was found [P]."""
    ca, cb = obs.obstacles[ia, :, :2], obs.obstacles[ib, :, :2]  # [P, M, 2] box centre - p
    box_a = obs.obstacle_mask[ia] & np.any(obs.obstacles[ia, :, 2:] > 0, -1)  # walls have zero size
    box_b = obs.obstacle_mask[ib] & np.any(obs.obstacles[ib, :, 2:] > 0, -1)
    diff = ca[:, :, None, :] - cb[:, None, :, :]  # [P, M, M, 2] = p(b) - p(a) for the same box
    dist = np.linalg.norm(diff, axis=-1)
    dist = np.where(box_a[:, :, None] & box_b[:, None, :], dist, np.inf)
    flat = dist.reshape(len(ia), -1).argmin(-1)
    best = dist.reshape(len(ia), -1)[np.arange(len(ia)), flat]
    shift = diff.reshape(len(ia), -1, 2)[np.arange(len(ia)), flat]
    return shift, best < SAME_BOX


def hindsight_pairs(obs: Observation, time: np.ndarray, group: np.ndarray, tau: float, r_sense: float):
    """Source and later indices of every clean (t, t + τ) pair of one robot, and the goal parts.

    ``group`` [P] identifies (map, robot) among clean points (-1: skip the point). Returns
    (src [Q], goal [Q, 4]).
    """
    ok = group >= 0
    idx = np.flatnonzero(ok)
    ticks = np.round(time[idx] * 1000).astype(np.int64)  # ms: exact keys for the time grid
    key = {(int(g), int(t)): int(i) for g, t, i in zip(group[idx], ticks, idx)}
    step = int(round(tau * 1000))
    src, dst = [], []
    for g, t, i in zip(group[idx], ticks, idx):
        j = key.get((int(g), int(t) + step))
        if j is not None:
            src.append(int(i))
            dst.append(j)
    src, dst = np.asarray(src, np.int64), np.asarray(dst, np.int64)
    if not len(src):
        return src, np.zeros((0, 4), np.float32)
    ga, gb = obs.goal[src, :2], obs.goal[dst, :2]
    unclipped = (np.linalg.norm(ga, axis=-1) < r_sense - CLIP_SLACK) & (np.linalg.norm(gb, axis=-1) < r_sense - CLIP_SLACK)
    shift = ga - gb  # (g - p(t)) - (g - p(t + τ)) = p(t + τ) - p(t)
    box_shift, seen = _box_shift(obs, src, dst)
    shift = np.where(unclipped[:, None], shift, box_shift)
    keep = unclipped | seen
    dv = obs.velocity[dst] - obs.velocity[src]
    goal = np.concatenate([shift, dv], axis=-1).astype(np.float32)
    return src[keep], goal[keep]


def relabel_shard(path: str, out_path: str, taus, fraction: float, seed: int) -> dict:
    """Write the hindsight copies of one shard; returns its counts."""
    obs, target, obs_cfg = read_shard(path)
    with np.load(path, allow_pickle=False) as z:
        missing = [n for n in ("map_index", "robot", "time") if n not in z.files]
        if missing:
            raise InputError(path, missing[0], "hindsight targets need the data's map_index, robot and time extras")
        extras = {n: z[n] for n in ("map_index", "robot", "time", "noisy", "weight") if n in z.files}
    clean = ~extras["noisy"].astype(bool) if "noisy" in extras else np.ones(len(target), bool)
    group = np.where(clean, extras["map_index"].astype(np.int64) * 1024 + extras["robot"], -1)
    weight = extras.get("weight", np.ones(len(target), np.float32))
    rng = np.random.default_rng([seed, len(target)])
    parts, counts = [], {"points": int(len(target)), "pairs": 0, "kept": 0}
    for tau in taus:
        src, goal = hindsight_pairs(obs, extras["time"], group, tau, obs_cfg.r_sense)
        counts["pairs"] += int(len(src))
        keep = rng.random(len(src)) < fraction
        parts.append((src[keep], goal[keep], np.full(int(keep.sum()), tau, np.float32)))
    src = np.concatenate([p[0] for p in parts])
    goal = np.concatenate([p[1] for p in parts])
    taus_of = np.concatenate([p[2] for p in parts])
    counts["kept"] = int(len(src))
    fields = {f: getattr(obs, f)[src] for f in OBS_FIELDS + tuple(ROBOT_FIELDS) if getattr(obs, f) is not None}
    fields["goal"] = goal
    write_shard(out_path, Observation(**fields), target[src], obs_cfg, map_index=extras["map_index"][src],
                robot=extras["robot"][src], time=extras["time"][src], noisy=np.zeros(len(src), bool),
                weight=weight[src], tau=taus_of)
    return counts


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m train.hindsight", description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True, help="expert data folder (train.data output)")
    ap.add_argument("--out", metavar="DIR", required=True, help="output folder of the hindsight shards")
    ap.add_argument("--tau", type=float, nargs="+", default=[0.2, 0.4, 0.6],
                    help="seconds ahead (multiples of the data's sample period)")
    ap.add_argument("--fraction", type=float, default=0.3, help="share of the pairs of each tau kept")
    ap.add_argument("--seed", type=int, default=0, help="seed of the kept pairs")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = ap.parse_args(argv)
    if not 0 < a.fraction <= 1:
        raise InputError(None, "--fraction", f"must be in (0, 1], got {a.fraction}")
    if any(t <= 0 for t in a.tau):
        raise InputError(None, "--tau", f"must be positive, got {a.tau}")
    paths = list_shards(a.data)
    if not paths:
        raise InputError(a.data, None, "no data shards (*.npz) found")
    total = {"points": 0, "pairs": 0, "kept": 0}
    done = 0
    for path in tqdm(paths, desc="hindsight", disable=a.no_progress):
        out_path = os.path.join(a.out, "shards", os.path.relpath(path, a.data).replace(os.sep, "_"))
        if os.path.exists(out_path):
            done += 1
            continue
        counts = relabel_shard(path, out_path, a.tau, a.fraction, a.seed)
        for k in total:
            total[k] += counts[k]
    atomic_write_json(os.path.join(a.out, "manifest.json"),
                      {"settings": {"data": os.path.abspath(a.data), "tau": a.tau, "fraction": a.fraction,
                                    "seed": a.seed},
                       "shards": len(paths), "counts_this_call": total, "skipped_done": done})
    print(f"hindsight: {total['kept']} copies from {total['pairs']} pairs of {total['points']} points "
          f"({len(paths) - done} shards; {done} were done) -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
