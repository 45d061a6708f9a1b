"""Train the distance head on cost-to-go labels from closed-loop steer rollouts.

``python -m train.distance --steer W --out W2 [--maps M] [--config small|paper]``

1. Roll out the trained steer policy alone on generated training maps (batched in JAX,
   :mod:`ldh_jax.learned.policy`).
2. Label the observations o^i(x_t) of every robot that *reached its own goal region* in
   a rollout with its cost-to-go Σ_{t ≤ t' < a_i} ‖u^i_t'‖² Δt to its arrival a_i (0 at
   arrival), keeping states every ``sample_period`` = 0.5 s (as the expert data does) and
   the arrival. Every edge before a rollout stops is collision-free, so a robot that
   arrived before another robot crashed still has a true cost-to-goal; robots that never
   arrive (they crashed, or the rollout stopped first, or timed out) give no labels: a sum
   up to a failure is no cost-to-goal, and it would teach the head that states just before
   a crash are cheap. Rollout, robot and arrival counts are reported.
3. Write the points as shards (``W2/data``; a rerun reuses them), train the distance head
   with the shared trainer (checkpoints, resume), and report the Spearman rank correlation
   of predicted against true cost-to-go on rollouts of held-out maps (``W2/heldout``).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import spearmanr
from tqdm import tqdm

from ldh_jax.exact.dynamics import goal_distance_sq
from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.core.fileio import atomic_write_json
from ldh_jax.generate import generate_maps
from ldh_jax.learned.checkpoints import load_head
from ldh_jax.learned.models import config_for
from ldh_jax.learned.observation import Observation, ObservationConfig, observe
from ldh_jax.learned.policy import RolloutConfig, add_outcomes, cost_to_go, outcome_counts, rollout_in_batches
from ldh_jax.learned.safety import SafetyConfig
from train.rollout import EVAL_CONFIGS, EVAL_SEED
from train.shards import list_shards, read_shard, write_shard
from train.trainer import CONFIGS, load_dataset, train

HELDOUT_SEED = EVAL_SEED + 1


SAMPLE_PERIOD = 0.5  # seconds between labelled states, as in the expert data


@functools.partial(jax.jit, static_argnums=(3, 4, 5))
def _label(states, controls, num_steps, obs_cfg: ObservationConfig, dt: float, stride: int, problems):
    """Labelled robot states of B rollouts: cost-to-go up to each robot's own arrival.

    Robot i *arrives* at the first step a_i ≤ num_steps where ‖x^i − g^i‖² ≤ ρ (its own
    goal region). Its states at every ``stride``-th step t ≤ a_i, and at a_i itself, are
    labelled Σ_{t ≤ t' < a_i} ‖u^i_t'‖² Δt (0 at arrival). Every edge before num_steps is
    collision-free, so this holds for a robot that arrived even when the rollout failed
    later (another robot crashed, or it did); a robot that never arrived gives no labels.

    Returns observations [B, J+N, N], cost-to-go [B, J+N, N] and keep [B, J+N, N]: J
    sampled times, then the N arrival times (column J+k keeps only robot k, and only when
    a_k is not itself a sampled time).
    """
    b, t1, n = states.shape[:3]
    d2 = jax.vmap(jax.vmap(goal_distance_sq, in_axes=(0, None)))(states, problems.goal)  # [B, T+1, N]
    steps = jnp.arange(t1)
    reach = (d2 <= (problems.goal_threshold / n)[:, None, None]) & (steps[None, :, None] <= num_steps[:, None, None])
    arrived = jnp.any(reach, axis=1)  # [B, N]
    arrive = jnp.argmax(reach, axis=1)  # [B, N], first arrival
    ctg = jax.vmap(lambda u, k: cost_to_go(u, k, dt))(controls, num_steps)  # [B, T, N]
    ctg = jnp.concatenate([ctg, jnp.zeros_like(ctg[:, :1])], axis=1)  # [B, T+1, N], suffix sums
    ctg = ctg - jnp.take_along_axis(ctg, arrive[:, None, :], axis=1)  # to the arrival, not the end
    grid = jnp.arange(0, t1, stride)  # [J]
    times = jnp.concatenate([jnp.broadcast_to(grid, (b, grid.size)), arrive], axis=1)  # [B, J+N]
    keep_grid = (grid[None, :, None] <= arrive[:, None, :]) & arrived[:, None, :]  # [B, J, N]
    keep_end = jnp.eye(n, dtype=bool)[None] & (arrived & (arrive % stride != 0))[:, :, None]  # [B, N(k), N(i)]
    keep = jnp.concatenate([keep_grid, keep_end], axis=1)
    sel = jax.vmap(lambda a, t: a[t])
    xs, cs = sel(states, times), sel(ctg, times)
    obs = jax.vmap(lambda x_b, p: jax.vmap(lambda x: observe(x, p.goal, p, obs_cfg))(x_b))(xs, problems)
    return obs, cs, keep


def rollout_points(policy, maps, cfg: RolloutConfig, batch: int = 128):
    """Cost-to-go points of every robot that reached its goal in a rollout of ``maps``.

    Returns (Observation [P], target [P], map index [P], counts dict).
    """
    stride = max(1, int(round(SAMPLE_PERIOD / cfg.dt)))
    obs_parts, tgt_parts, id_parts = [], [], []
    counts = {**outcome_counts(len(maps)), "robot_runs": 0, "robots_arrived": 0}
    for part in rollout_in_batches(policy, maps, cfg, batch):
        start, chunk, probs, res = part.first, part.maps, part.problems, part.result
        obs, ctg, keep = _label(res.states, res.controls, res.num_steps, cfg.obs, cfg.dt, stride, probs)
        add_outcomes(counts, res, len(chunk))
        rows = np.asarray(keep)[: len(chunk)]  # [b, J+N, N]
        counts["robot_runs"] += len(chunk) * probs.num_robots
        counts["robots_arrived"] += int(np.sum(np.any(rows, axis=1)))
        obs_parts.append(jax.tree.map(lambda a: np.asarray(a)[: len(chunk)][rows], obs))
        tgt_parts.append(np.asarray(ctg)[: len(chunk)][rows])
        ids = np.broadcast_to(np.arange(start, start + len(chunk))[:, None, None], rows.shape)
        id_parts.append(ids[rows])
    cat = jax.tree.map(lambda *a: np.concatenate(a), *obs_parts)
    return cat, np.concatenate(tgt_parts), np.concatenate(id_parts), counts


def build_rollout_shards(policy, out_dir: str, configs, maps_per_config: int, seed: int, cfg: RolloutConfig,
                         progress: bool = True) -> dict:
    """One shard per (robots, density); existing shards are kept (resumable). Returns counts."""
    stats = {}
    for n, d in tqdm(configs, desc="rollouts", disable=not progress):
        name = f"rollouts_n{n}_d{int(round(d * 100)):02d}_s{seed}_m{maps_per_config}"
        path = os.path.join(out_dir, name + ".npz")
        meta_path = os.path.join(out_dir, name + ".json")
        if os.path.exists(path) and os.path.exists(meta_path):
            with open(meta_path) as fh:
                stats[name] = json.load(fh)
            continue
        t0 = time.perf_counter()
        maps = generate_maps(n, d, maps_per_config, seed)
        obs, tgt, ids, counts = rollout_points(policy, maps, cfg)
        counts.update(points=int(len(tgt)), seconds=time.perf_counter() - t0, robots=n, density=d)
        write_shard(path, obs, tgt, cfg.obs, map_index=ids)
        atomic_write_json(meta_path, counts)
        stats[name] = counts
    return stats


def predict(head, obs: Observation, chunk: int = 65536) -> np.ndarray:
    out = []
    p = len(obs.goal)
    for s in range(0, p, chunk):
        part = jax.tree.map(lambda a: jnp.asarray(a[s:s + chunk]), obs)
        m = len(part.goal)
        if m < chunk and p > chunk:  # pad the tail: one compiled shape
            part = jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], chunk - m, 0)]), part)
        out.append(np.asarray(head(part))[:m])
    return np.concatenate(out) if out else np.zeros(0)


def spearman_by_config(head, held_dir: str) -> dict:
    """Spearman of predicted against true cost-to-go per held-out shard (one per team size and density)."""
    out = {}
    for path in list_shards(held_dir):
        obs, target, _ = read_shard(path)
        if len(target) > 1:
            name = os.path.splitext(os.path.basename(path))[0]
            out[name] = {"points": int(len(target)), "spearman": float(spearmanr(predict(head, obs), target).statistic)}
    return out


def train_distance(steer: str, workdir: str, config: str = "small", seed: int = 0, *, maps: int = 200,
                   heldout_maps: int = 40, configs=EVAL_CONFIGS, stop_after: int | None = None,
                   progress: bool = True, safety: bool = False, **overrides) -> dict:
    steer_head = load_head(steer, "steer")
    # With ``safety`` the labels are the cost-to-go of the policy behind the safety layer,
    # the one the planner's H_s then proposes too.
    cfg = RolloutConfig(obs=steer_head.obs_cfg, safety=SafetyConfig() if safety else None)
    os.makedirs(workdir, exist_ok=True)
    data_dir = os.path.join(workdir, "data")
    held_dir = os.path.join(workdir, "heldout")
    t0 = time.perf_counter()
    train_stats = build_rollout_shards(steer_head.fn, data_dir, configs, maps, seed, cfg, progress)
    held_stats = build_rollout_shards(steer_head.fn, held_dir, configs, heldout_maps, HELDOUT_SEED, cfg, progress)
    rollout_seconds = time.perf_counter() - t0
    if not list_shards(data_dir) or sum(s["points"] for s in train_stats.values()) == 0:
        raise InputError(data_dir, None, "no robot reached its goal in the steer rollouts, so no cost-to-go points to train on")
    data = load_dataset(data_dir)
    train_cfg = dataclasses.replace(CONFIGS[config], seed=seed, **overrides)
    # Output unit: the mean label, rounded, so softplus works near O(1) (fixed in the config).
    scale = float(f"{max(float(np.mean(data.target)), 1e-3):.2g}")
    model_cfg = config_for("distance", data.obs_cfg, distance_scale=scale)
    res = train(data, model_cfg, train_cfg, workdir, stop_after=stop_after, progress=progress,
                info={"steer": os.path.abspath(steer), "points": data.size, "config": config})
    summary = {
        "kind": "distance", "config": config, "seed": seed, "safety": safety, "points": data.size,
        "n_train": res.n_train,
        "n_val": res.n_val, "best_epoch": res.best_epoch, "best_val_loss": res.best_val_loss,
        "epochs_done": len(res.history), "train_seconds_total": sum(h["seconds"] for h in res.history),
        "rollout_seconds_this_call": rollout_seconds, "distance_scale": scale,
        "train_rollouts": train_stats, "heldout_rollouts": held_stats,
        "failed_rollouts": ("robots that reached their goal before the rollout stopped are labelled up to their"
                            " arrival; robots that never arrived are dropped"),
    }
    if len(res.history) >= train_cfg.epochs and list_shards(held_dir):
        held = load_dataset(held_dir)
        if held.size > 1:
            head = load_head(workdir, "distance")
            pred = predict(head, held.obs)
            summary["heldout_points"] = held.size
            summary["spearman"] = float(spearmanr(pred, held.target).statistic)
            summary["heldout_mse"] = float(np.mean((pred - held.target) ** 2))
            summary["spearman_by_config"] = spearman_by_config(head, held_dir)
    atomic_write_json(os.path.join(workdir, "summary.json"), summary)
    return summary


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m train.distance", description="Train the distance head.")
    ap.add_argument("--steer", required=True, help="steer workdir or checkpoint")
    ap.add_argument("--out", required=True, metavar="DIR", help="training folder (checkpoints, metrics; a rerun resumes)")
    ap.add_argument("--config", default="small", choices=sorted(CONFIGS), help="model and training preset")
    ap.add_argument("--seed", type=int, default=0, help="training-map seed and training seed")
    ap.add_argument("--maps", type=int, default=200, help="training maps per (robots, density)")
    ap.add_argument("--heldout-maps", type=int, default=40, help="held-out maps per (robots, density)")
    ap.add_argument("--epochs", type=int, default=None, help="override the config's epoch count")
    ap.add_argument("--robots", type=int, nargs="+", default=sorted({n for n, _ in EVAL_CONFIGS}),
                    help="robot counts of the rollout maps")
    ap.add_argument("--density", type=float, nargs="+", default=sorted({d for _, d in EVAL_CONFIGS}),
                    help="obstacle densities of the rollout maps")
    ap.add_argument("--safety", default="off", choices=("on", "off"),
                    help="roll the steer policy out behind the safety layer, as H_s runs in the planner with --safety on")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)
    over = {} if args.epochs is None else {"epochs": args.epochs}
    configs = tuple((n, d) for n in args.robots for d in args.density)
    s = train_distance(args.steer, args.out, args.config, args.seed, maps=args.maps,
                       heldout_maps=args.heldout_maps, configs=configs, safety=args.safety == "on",
                       progress=not args.no_progress, **over)
    ok = sum(v["success"] for v in s["train_rollouts"].values())
    tot = sum(v["maps"] for v in s["train_rollouts"].values())
    arr = sum(v.get("robots_arrived", 0) for v in s["train_rollouts"].values())
    rob = sum(v.get("robot_runs", 0) for v in s["train_rollouts"].values())
    print(f"distance: {s['points']} points from {arr}/{rob} robots that arrived ({ok}/{tot} rollouts succeeded), best val MSE"
          f" {s['best_val_loss']:.4g} at epoch {s['best_epoch']}")
    if "spearman" in s:
        print(f"held-out Spearman {s['spearman']:.3f} on {s['heldout_points']} points")
        for name, v in s["spearman_by_config"].items():
            print(f"  {name}: Spearman {v['spearman']:.3f} on {v['points']} points")
    return 0


if __name__ == "__main__":
    sys.exit(main())
