"""Expert demonstration datasets: observation -> expert acceleration, sharded and resumable.

``python -m train.data --robots 4 8 16 --density 0.1 0.2 --maps N --out DIR --seed 0
--workers W --shard i/n`` generates N paper maps per (robots, density) configuration (``--placement free``: starts
and goals anywhere in free space), runs
the expert on them in W worker processes (spawn start method: JAX does not survive a fork
after it has initialised), samples every robot's state and acceleration every
``--sample-period`` seconds (default 0.1 s, the closed loop's step), computes the
observations with the shared :mod:`ldh_jax.learned.observation` module (vmapped JAX) and writes
one shard of ``maps_per_shard`` maps at a time with :mod:`train.shards`.

Resumable: a shard that exists is complete (atomic writes) and is skipped on a rerun.
``--shard i/n`` keeps every n-th shard, so a cluster array job can split the work.
Statistics (points per configuration, action norms, kept/dropped maps and why, and the
throughput of the run) go to stdout and to ``DIR/manifest.json``.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import multiprocessing
import os
import sys
import time
import zlib
from typing import Iterable, Optional

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.expert import ExpertConfig, solve_expert
from ldh_jax.core.fileio import atomic_write_text
from ldh_jax.core.settings import guard_settings
from ldh_jax.generate import PLACEMENTS, RANDOM_ROBOTS, generate_maps
from ldh_jax.learned.guidance import GuidanceConfig, waypoints, with_fields
from ldh_jax.learned.observation import Observation, ObservationConfig, observe
from ldh_jax.instances.problem import Instance, to_problem
from train.shards import list_shards, write_shard



@dataclasses.dataclass(frozen=True)
class DataConfig:
    robots: tuple[int, ...] = (4, 8)
    densities: tuple[float, ...] = (0.1, 0.2)
    maps: int = 10  # maps per (robots, density) configuration
    seed: int = 0
    placement: str = "cells"  # starts and goals at cell centres or anywhere in free space (ldh_jax.generate)
    # Every robot a type of its own, its radius, v_max and a_max uniform in these ranges (ldh_jax.generate's
    # RANDOM_ROBOTS for the heads that read them); None: the paper's robot.
    robot_ranges: Optional[tuple] = None
    # The goal part of every sample a waypoint on the robot's own shortest path (ldh_jax.learned.guidance), as
    # guided policy steps see it in the closed loop and the planner; None: the robot's goal, the paper's way.
    guidance: Optional[GuidanceConfig] = None
    maps_per_shard: int = 25
    # Every Euler node is a sample (0.1 s): the closed loop holds each action for one 0.1 s
    # step, so each label is exactly the acceleration the policy is asked to hold.
    sample_period: float = 0.1  # seconds between samples along each trajectory
    label_hold: float = 0.1  # label = the expert's mean acceleration over this long from the sample [s]
    sample_window: float = 0.0  # > 0: only samples in the first this many seconds (DAgger: the visited state)
    # DART-style noise: copies of each sample with the robot's own state perturbed, labelled
    # with the expert's acceleration plus a PD term back onto the expert's state at that time.
    noise_copies: int = 2
    noise_position: float = 0.1  # std of the position perturbation [m]
    noise_velocity: float = 0.1  # std of the velocity perturbation [m/s]
    track_kp: float = 1.0  # [1/s^2]
    track_kd: float = 1.5  # [1/s]
    stretch_weight: float = 0.5  # a time-stretched plan's points weigh stretch_weight ** retries
    point_weight: float = 1.0  # every point's loss weight is multiplied by this (DAgger's few labels weigh more)
    obs: ObservationConfig = ObservationConfig()
    expert: ExpertConfig = ExpertConfig()
    soft_expert: Optional[ExpertConfig] = None  # tried where ``expert`` drops a map (DAgger's hard starts)


@dataclasses.dataclass(frozen=True)
class ShardSpec:
    name: str  # file stem: configuration and map range, e.g. n8_d20_000025-000050
    robots: int
    density: float
    first: int  # map indices [first, stop)
    stop: int


def config_tag(robots: int, density: float) -> str:
    return f"n{robots}_d{int(round(density * 100)):02d}"


def shard_specs(cfg: DataConfig) -> list[ShardSpec]:
    """All shards, configurations interleaved, so that a partial dataset stays balanced."""
    out = []
    for first in range(0, cfg.maps, cfg.maps_per_shard):
        for n in cfg.robots:
            for d in cfg.densities:
                stop = min(cfg.maps, first + cfg.maps_per_shard)
                out.append(ShardSpec(f"{config_tag(n, d)}_{first:06d}-{stop:06d}", n, d, first, stop))
    return out


def select(specs: list[ShardSpec], index: int, count: int) -> list[ShardSpec]:
    return [s for k, s in enumerate(specs) if k % count == index]


def _free(x: np.ndarray, inst: Instance, others: np.ndarray) -> np.ndarray:
    """[S] bool: the disc of the robot at positions x [S, 2] clears boxes, walls and the
    other robots' positions others [S, N-1, 2] (with 1 cm to spare)."""
    r = float(np.max(inst.radius)) + 0.01
    ok = np.all((x >= inst.workspace_min + r) & (x <= inst.workspace_max - r), axis=-1)
    if inst.num_obstacles:
        cp = np.clip(x[:, None], inst.box_lo[None], inst.box_hi[None])
        ok &= np.all(np.linalg.norm(cp - x[:, None], axis=-1) > r, axis=-1)
    if others.shape[1]:
        ok &= np.all(np.linalg.norm(others - x[:, None], axis=-1) > 2 * r, axis=-1)
    return ok


def _noisy_copies(states, labels, keep, inst: Instance, cfg: "DataConfig", rng: np.random.Generator):
    """DART-style copies of the samples: states [S, N, 4], labels [S, N, 2], keep [S, N].

    In each copy every robot's own state is perturbed (the others stay on the expert's
    plan) and labelled with the expert's acceleration plus a PD term back onto the
    expert's state, clipped to the bound; perturbed discs that would overlap a box, a wall
    or a robot are not kept. Returns the copies stacked along S (states, labels, keep).
    """
    s, n = keep.shape
    out_x, out_u, out_k = [], [], []
    a_max = np.asarray(inst.max_acceleration, float)
    v_max = np.asarray(inst.max_velocity, float)
    for _ in range(cfg.noise_copies):
        for i in range(n):
            x = states.copy()
            dp = rng.normal(0.0, cfg.noise_position, (s, 2))
            dv = rng.normal(0.0, cfg.noise_velocity, (s, 2))
            v = states[:, i, 2:] + dv
            v *= np.minimum(1.0, v_max[i] / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12))
            x[:, i, :2] += dp
            x[:, i, 2:] = v
            u = labels[:, i] + cfg.track_kp * (states[:, i, :2] - x[:, i, :2]) + cfg.track_kd * (states[:, i, 2:] - v)
            u *= np.minimum(1.0, a_max[i] / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-12))
            k = np.zeros_like(keep)
            k[:, i] = keep[:, i] & _free(x[:, i, :2], inst, np.delete(x[:, :, :2], i, axis=1))
            lab = labels.copy()
            lab[:, i] = u
            out_x.append(x)
            out_u.append(lab)
            out_k.append(k)
    return np.concatenate(out_x), np.concatenate(out_u), np.concatenate(out_k)


def sample_map(job: tuple[Instance, "DataConfig"]) -> dict:
    """Worker: run the expert on one map and sample its trajectory (see :class:`DataConfig`).

    A robot's samples stop at its own arrival (it is at rest on its goal from then on, and
    parked states would teach the policy nothing but to stand still). ``keep`` [S, N] says
    which robots count at each sample; the others are still present as neighbours.
    """
    inst, cfg = job
    res = solve_expert(inst, cfg.expert)
    softened = False
    if not res.kept and cfg.soft_expert is not None:
        soft = solve_expert(inst, cfg.soft_expert)
        softened = soft.kept
        res = soft if soft.kept else res
    out = {"softened": softened, "name": inst.name, "status": res.status, "reason": res.reason, "retries": res.retries,
           "seconds": res.seconds}
    if res.kept:
        sol = res.solution
        dt = float(sol.robots[0].durations[0])
        every = max(1, int(round(cfg.sample_period / dt)))
        hold = max(1, int(round(cfg.label_hold / dt)))
        xs = np.stack([r.states for r in sol.robots], axis=1)  # [K+1, N, 4]
        us = np.stack([r.actions for r in sol.robots], axis=1)  # [K, N, 2]
        k = len(us)
        stop = k if cfg.sample_window <= 0 else min(k, max(1, int(round(cfg.sample_window / dt))))
        idx = np.arange(0, stop, every)
        # Mean acceleration over the hold: the velocity change over it, divided by its length.
        end = np.minimum(idx + hold, k)
        labels = (xs[end, :, 2:] - xs[idx, :, 2:]) / ((end - idx) * dt)[:, None, None]
        arrivals = np.asarray(res.arrivals if res.arrivals else [k] * inst.num_robots)
        keep = idx[:, None] < arrivals[None, :]
        states = xs[idx]
        times = np.tile(idx * dt, 1 + cfg.noise_copies * inst.num_robots if cfg.noise_copies else 1)
        if cfg.noise_copies:
            rng = np.random.default_rng([cfg.seed, 31, zlib.crc32(inst.name.encode())])
            nx, nu, nk = _noisy_copies(states, labels, keep, inst, cfg, rng)
            states, labels, keep = (np.concatenate([a, b]) for a, b in ((states, nx), (labels, nu), (keep, nk)))
        out["states"] = states.astype(np.float32)  # [S, N, 4]
        out["actions"] = labels.astype(np.float32)  # [S, N, 2]
        out["keep"] = keep  # [S, N]
        out["times"] = times.astype(np.float32)  # [S]
        out["noisy"] = np.arange(len(states)) >= len(idx)  # [S]
    return out


def make_observer(cfg: ObservationConfig, guidance: Optional[GuidanceConfig] = None):
    """Jitted observations of S sampled joint states: x [S, N, 4] -> Observation [S, N, ...].

    With ``guidance`` (the problem then carries its fields) each robot's goal part is its waypoint at that state,
    as a guided closed loop observes it."""
    def one(x, goal, problem):
        target = goal if guidance is None else waypoints(x, goal, problem, guidance)
        return observe(x, target, problem, cfg)

    return jax.jit(jax.vmap(one, in_axes=(0, None, None)))


def _bucket(s: int) -> int:
    return max(64, 1 << (s - 1).bit_length())  # few shapes, so few compiles


def shard_arrays(instances: list[Instance], samples: list[dict], observer, cfg: DataConfig):
    """Observations, targets and per-point extras of one shard's kept maps."""
    fields = collections.defaultdict(list)
    for k, (inst, smp) in enumerate(zip(instances, samples)):
        if "states" not in smp:
            continue
        x = smp["states"]
        s, n = x.shape[:2]
        pad = np.concatenate([x, np.repeat(x[-1:], _bucket(s) - s, axis=0)])
        problem = to_problem(inst, max_obstacles=max(1, inst.num_obstacles))
        if cfg.guidance is not None:
            problem = jax.tree.map(lambda a: a[0], with_fields(jax.tree.map(lambda a: a[None], problem), cfg.guidance))
        obs = observer(jnp.asarray(pad), jnp.asarray(inst.goals, jnp.float32), problem)
        keep = smp["keep"].reshape(s * n)
        obs = jax.tree.map(lambda a: np.asarray(a)[:s].reshape((s * n,) + a.shape[2:])[keep], obs)
        fields["obs"].append(obs)
        fields["target"].append(smp["actions"].reshape(s * n, 2)[keep])
        fields["map_index"].append(np.full(s * n, k, np.int32)[keep])
        fields["robot"].append(np.tile(np.arange(n, dtype=np.int32), s)[keep])
        fields["time"].append(np.repeat(smp["times"], n)[keep])
        fields["noisy"].append(np.repeat(smp["noisy"], n)[keep])
        w = cfg.point_weight * cfg.stretch_weight ** smp["retries"]
        fields["weight"].append(np.full(int(keep.sum()), w, np.float32))
    if not fields["obs"]:  # every map dropped: an empty shard still marks the work done
        c = cfg.obs
        obs = Observation(np.zeros((0, 4), np.float32), np.zeros((0, c.max_neighbors, 4), np.float32),
                          np.zeros((0, c.max_neighbors), bool), np.zeros((0, c.max_obstacles, 4), np.float32),
                          np.zeros((0, c.max_obstacles), bool), np.zeros((0, 2), np.float32),
                          np.zeros((0, 3), np.float32), np.zeros((0, c.max_neighbors, 3), np.float32))
        extra = {"map_index": np.zeros(0, np.int32), "robot": np.zeros(0, np.int32), "time": np.zeros(0, np.float32),
                 "noisy": np.zeros(0, bool), "weight": np.zeros(0, np.float32)}
        return obs, np.zeros((0, 2), np.float32), extra
    obs = jax.tree.map(lambda *a: np.concatenate(a), *fields["obs"])
    extra = {k: np.concatenate(fields[k]) for k in ("map_index", "robot", "time", "noisy", "weight")}
    return obs, np.concatenate(fields["target"]), extra


def shard_stats(spec: ShardSpec, samples: list[dict], target: np.ndarray) -> dict:
    norms = np.linalg.norm(target, axis=1) if len(target) else np.zeros(0)
    return {
        "name": spec.name, "robots": spec.robots, "density": spec.density, "maps": len(samples),
        "kept": sum(s["status"] == "kept" for s in samples),
        "retried": sum(1 for s in samples if s["status"] == "kept" and s["retries"]),
        "dropped_reasons": dict(collections.Counter(s["reason"].split(":")[0] for s in samples if s["status"] != "kept")),
        "points": int(len(target)), "expert_seconds": float(sum(s["seconds"] for s in samples)),
        "action_norm_sum": float(norms.sum()), "action_norm_sq_sum": float(np.sum(norms**2)),
        "action_norm_max": float(norms.max()) if len(norms) else 0.0,
        "names": [s["name"] for s in samples],
    }


def read_stats(path: str) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return json.loads(str(z["stats_json"]))


def aggregate(stats: Iterable[dict]) -> dict:
    """Dataset statistics per configuration (and in total) from the shards' own stats."""
    per = collections.defaultdict(lambda: collections.Counter())
    maxima = collections.defaultdict(float)
    reasons = collections.defaultdict(collections.Counter)
    for st in stats:
        for tag in (config_tag(st["robots"], st["density"]), "total"):
            c = per[tag]
            for key in ("maps", "kept", "retried", "points", "expert_seconds", "action_norm_sum", "action_norm_sq_sum"):
                c[key] += st[key]
            c["shards"] += 1
            maxima[tag] = max(maxima[tag], st["action_norm_max"])
            reasons[tag].update(st["dropped_reasons"])
    out = {}
    for tag, c in per.items():
        p = max(1, c["points"])
        mean = c["action_norm_sum"] / p
        out[tag] = {
            "shards": c["shards"], "maps": c["maps"], "kept": c["kept"], "retried": c["retried"],
            "dropped": c["maps"] - c["kept"], "dropped_reasons": dict(reasons[tag]),
            "success_rate": c["kept"] / max(1, c["maps"]), "points": c["points"],
            "seconds_per_map": c["expert_seconds"] / max(1, c["maps"]),
            "action_norm_mean": mean, "action_norm_std": float(np.sqrt(max(0.0, c["action_norm_sq_sum"] / p - mean**2))),
            "action_norm_max": maxima[tag],
        }
    return out


# Settings that may change between runs on one folder: more maps or more configurations
# only add shards (a partial last shard is replaced by the full one).
_EXTENDABLE = ("robots", "densities", "maps")


def _settings(cfg: DataConfig) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def _fixed(settings: dict) -> dict:
    return {k: v for k, v in settings.items() if k not in _EXTENDABLE}


def check_settings(out_dir: str, cfg: DataConfig) -> None:
    guard_settings(out_dir, _settings(cfg), "a dataset", fixed=_fixed, older=_settings(DataConfig()))


def _drop_overlaps(spec: ShardSpec, existing: dict) -> None:
    """Remove the shorter partial shards (same configuration and first map) ``spec`` supersedes."""
    prefix = spec.name.split("-")[0] + "-"
    for name in [k for k in existing if k.startswith(prefix) and k != spec.name]:
        if int(name.rsplit("-", 1)[1]) < spec.stop:
            os.remove(existing.pop(name))


def _jobs(pending: list[ShardSpec], cfg: DataConfig):
    cache: dict = {}
    for spec in pending:
        key = (spec.robots, spec.density)
        if key not in cache:
            ranges = None if cfg.robot_ranges is None else tuple(tuple(r) for r in cfg.robot_ranges)
            cache[key] = generate_maps(spec.robots, spec.density, cfg.maps, cfg.seed, placement=cfg.placement,
                                       robot_ranges=ranges)
        yield spec, cache[key][spec.first:spec.stop]


def write_expert_shards(shard_dir: str, jobs, total_maps: int, cfg: DataConfig, workers: int = 1,
                        progress: bool = True, existing: dict | None = None, desc: str = "expert maps"):
    """Run the expert on each (ShardSpec, instances) of ``jobs`` and write one shard per spec.

    Writes are atomic, so an interrupted run leaves only complete shards. ``existing``
    (name -> path) lets a longer shard replace the partial ones it supersedes.
    Returns (maps run, points written).
    """
    existing = {} if existing is None else existing
    observer = make_observer(cfg.obs, cfg.guidance)
    bar = tqdm(total=total_maps, desc=desc, unit="map", disable=not progress)
    run_maps = run_points = run_kept = 0
    pool = None
    try:
        for spec, instances in jobs:
            if pool is None and workers > 0:
                pool = multiprocessing.get_context("spawn").Pool(workers)
            work = [(inst, cfg) for inst in instances]
            results = []
            for res in (pool.imap(sample_map, work) if pool else map(sample_map, work)):
                results.append(res)
                bar.update(1)
            obs, target, extra = shard_arrays(instances, results, observer, cfg)
            stats = shard_stats(spec, results, target)
            path = os.path.join(shard_dir, spec.name + ".npz")
            write_shard(path, obs, target, cfg.obs, stats_json=np.asarray(json.dumps(stats)), **extra)
            existing[spec.name] = path
            _drop_overlaps(spec, existing)
            run_maps += len(results)
            run_points += len(target)
            run_kept += sum(r["status"] == "kept" for r in results)
            bar.set_postfix(points=run_points, kept=f"{run_kept}/{run_maps}")
    finally:
        bar.close()
        if pool:
            pool.close()
            pool.join()
    return run_maps, run_points


def build_dataset(out_dir: str, cfg: DataConfig, workers: int = 1, shard: tuple[int, int] = (0, 1),
                  progress: bool = True) -> dict:
    """Write every pending shard of this job's slice; return the manifest (also written)."""
    check_settings(out_dir, cfg)
    shard_dir = os.path.join(out_dir, "shards")
    specs = select(shard_specs(cfg), *shard)
    existing = {os.path.splitext(os.path.basename(p))[0]: p for p in list_shards(shard_dir)}
    for s in specs:
        if s.name in existing:
            _drop_overlaps(s, existing)
    pending = [s for s in specs if s.name not in existing]
    total_maps = sum(s.stop - s.first for s in pending)
    t0 = time.perf_counter()
    run_maps, run_points = write_expert_shards(shard_dir, _jobs(pending, cfg), total_maps, cfg, workers, progress,
                                               existing)
    seconds = time.perf_counter() - t0
    all_stats = [read_stats(p) for p in list_shards(shard_dir)]
    manifest = {
        "settings": _settings(cfg),
        "shard_job": f"{shard[0]}/{shard[1]}",
        "shards_written_this_run": len(pending),
        "shards_skipped_this_run": len(specs) - len(pending),
        "throughput": {"workers": workers, "seconds": seconds, "maps": run_maps, "points": run_points,
                       "maps_per_s": run_maps / seconds if run_maps else 0.0,
                       "points_per_s": run_points / seconds if run_maps else 0.0},
        "stats": aggregate(all_stats),
    }
    name = "manifest.json" if shard[1] == 1 else f"manifest.shard{shard[0]}of{shard[1]}.json"
    atomic_write_text(os.path.join(out_dir, name), json.dumps(manifest, indent=1))
    return manifest


def parse_shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise InputError(None, "--shard", f"expected i/n with integers, got {text!r}") from None
    if n < 1 or not 0 <= i < n:
        raise InputError(None, "--shard", f"need 0 <= i < n, got {text!r}")
    return i, n


def report(manifest: dict) -> str:
    lines = []
    for tag, st in sorted(manifest["stats"].items()):
        why = ", ".join(f"{k} x{v}" for k, v in st["dropped_reasons"].items())
        lines.append(f"  {tag:8s} maps {st['maps']:5d} kept {st['kept']:5d} ({100 * st['success_rate']:.1f}%)"
                     f" retried {st['retried']:4d} points {st['points']:8d} |a| mean {st['action_norm_mean']:.3f}"
                     f" std {st['action_norm_std']:.3f} max {st['action_norm_max']:.3f}"
                     f" {st['seconds_per_map']:.2f} s/map" + (f" dropped: {why}" if why else ""))
    tp = manifest["throughput"]
    lines.append(f"this run: {tp['maps']} maps, {tp['points']} points in {tp['seconds']:.1f} s "
                 f"({tp['maps_per_s']:.3f} maps/s, {tp['points_per_s']:.1f} points/s, {tp['workers']} workers)")
    return "\n".join(lines)


# ValueError: the generator cannot place the robots at this density.
@cli_main(ValueError)
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m train.data", description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, nargs="+", default=list(DataConfig.robots), help="robot counts of the maps")
    ap.add_argument("--density", type=float, nargs="+", default=list(DataConfig.densities),
                    help="obstacle densities of the maps")
    ap.add_argument("--maps", type=int, default=DataConfig.maps, help="maps per (robots, density)")
    ap.add_argument("--out", metavar="DIR", required=True, help="output folder of the shards (resumable)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the maps")
    ap.add_argument("--placement", default=DataConfig.placement, choices=PLACEMENTS,
                    help="starts and goals at cell centres (the paper's maps) or anywhere in free space")
    ap.add_argument("--random-robots", action="store_true",
                    help="every robot a type of its own, its radius, v_max and a_max drawn from ldh_jax.generate's "
                         "RANDOM_ROBOTS (data for heads that read robot parameters, train.steer --robot-features)")
    ap.add_argument("--guidance", default="off", choices=("on", "off"),
                    help="on: every sample's goal part is the robot's waypoint on its own shortest path, as guided "
                         "policy steps see it in the closed loop and the planner (off: its goal, the paper's way)")
    ap.add_argument("--workers", type=int, default=1, help="expert worker processes (0: in this process)")
    ap.add_argument("--shard", default="0/1", help="i/n: this job's share of the shards")
    ap.add_argument("--maps-per-shard", type=int, default=DataConfig.maps_per_shard, help="maps per shard file")
    ap.add_argument("--sample-period", type=float, default=DataConfig.sample_period,
                    help="seconds between samples (each label is the 0.1 s action held from there)")
    ap.add_argument("--noise-copies", type=int, default=DataConfig.noise_copies,
                    help="DART-style perturbed copies of each sample (tracking labels)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    shard = parse_shard(args.shard)
    if args.sample_period <= 0:
        raise InputError(None, "--sample-period", f"must be > 0, got {args.sample_period}")
    if args.noise_copies < 0:
        raise InputError(None, "--noise-copies", f"must be >= 0, got {args.noise_copies}")
    if any(n < 1 for n in args.robots):
        raise InputError(None, "--robots", f"robot counts must be >= 1, got {args.robots}")
    if any(not 0 <= d < 1 for d in args.density):
        raise InputError(None, "--density", f"densities must be in [0, 1), got {args.density}")
    for flag, value, low in (("--maps", args.maps, 1), ("--workers", args.workers, 0),
                             ("--maps-per-shard", args.maps_per_shard, 1)):
        if value < low:
            raise InputError(None, flag, f"must be >= {low}, got {value}")
    cfg = DataConfig(robots=tuple(args.robots), densities=tuple(args.density), maps=args.maps, seed=args.seed,
                     placement=args.placement, maps_per_shard=args.maps_per_shard, sample_period=args.sample_period,
                     noise_copies=args.noise_copies, robot_ranges=RANDOM_ROBOTS if args.random_robots else None,
                     guidance=GuidanceConfig() if args.guidance == "on" else None)
    manifest = build_dataset(args.out, cfg, args.workers, shard, progress=not args.no_progress)
    print(report(manifest))
    return 0


if __name__ == "__main__":
    sys.exit(main())
