"""DAgger for the steer head: expert labels on the states the steer policy itself visits.

``python -m train.dagger --steer W --out DIR --maps M [--robots 4 8] [--density 0.1 0.2]
[--seed S] [--workers K]``

Behaviour cloning only sees the expert's own states, so the policy's small errors lead it
where it has no labels (most closed-loop failures are collisions a few seconds in). One
DAgger round fixes that distribution shift:

1. Roll out the steer policy alone on M generated maps per (robots, density) (batched,
   :mod:`ldh_jax.learned.policy`, the same closed loop as the evaluation).
2. From every rollout take ``uniform_states`` joint states it visited at uniform steps, and
   ``end_states`` 0.5–4 s before its end (just before a collision, for a failed rollout,
   which is where the policy needs to learn to recover). With ``--only-failed``, only the
   rollouts that failed give states: at a timeout those are where the policy stalls (a
   robot at rest, far from its goal, whose head outputs almost nothing).
3. Make each such state (positions *and* velocities) the start of a new instance (same
   obstacles and goals) and run the expert (:mod:`ldh_jax.expert`) on it. Where the default
   expert refuses the start (robots closer than its conflict distance, no room for its
   margins), a softer one (smaller margins) tries again; what both refuse is dropped with
   the reason, as in :mod:`train.data`.
4. Keep only the label of the visited state itself: the expert's mean acceleration over
   the first 0.1 s of its replan (the rest of the replan is the expert's own states, which
   the expert data already covers). Shards have the format of :mod:`train.data`
   (``DIR/shards``); ``train.steer --data DATA DIR`` trains on both.

Resumable: the rollouts are deterministic for (head, seed), so a rerun rebuilds the same
start states and skips the shards already written. ``DIR/settings.json`` guards the folder
against another head or other settings.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import sys
import time

import jax
import numpy as np

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.expert import ExpertConfig, RefineConfig
from ldh_jax.core.fileio import atomic_write_text
from ldh_jax.generate import PLACEMENTS, generate_maps
from ldh_jax.learned.checkpoints import load_head
from ldh_jax.instances.problem import Instance
from ldh_jax.learned.policy import RolloutConfig, add_outcomes, outcome_counts, rollout_in_batches
from ldh_jax.learned.safety import SafetyConfig
from ldh_jax.core.settings import guard_settings
from train.data import (DataConfig, ShardSpec, aggregate, config_tag, list_shards, read_stats,
                        report, write_expert_shards)

def _dagger_data() -> DataConfig:
    """Expert labels for DAgger: only the visited state itself (the first sample of the
    replan), no noise copies, and a softer expert for the hard starts the policy reaches
    (close to a box or a robot, moving), which the default margins would refuse."""
    soft = ExpertConfig(node_margin=0.0, conflict_gap=0.01, refine=RefineConfig(eps=0.002))
    # One label per robot and visited state is few next to the expert data's millions, so
    # each counts 10 times in the loss.
    return DataConfig(sample_window=0.1, noise_copies=0, soft_expert=soft, point_weight=10.0)


@dataclasses.dataclass(frozen=True)
class DaggerConfig:
    robots: tuple[int, ...] = (4, 8)
    densities: tuple[float, ...] = (0.1, 0.2)
    maps: int = 100  # rollout maps per (robots, density)
    seed: int = 101  # map seed: keep it apart from the expert data's and the evaluations'
    uniform_states: int = 6  # visited states per rollout, spread uniformly over it
    end_states: int = 2  # and these many 0.5–4 s before its end (just before a crash, for a failed one)
    before_end: tuple[float, float] = (0.5, 4.0)  # seconds before the rollout's end [lo, hi]
    rollout_batch: int = 256
    safety: bool = False  # roll the policy out with the safety layer (ldh_jax.learned.safety)
    only_failed: bool = False  # label only rollouts that failed (stuck at a timeout, or about to crash)
    data: DataConfig = dataclasses.field(default_factory=_dagger_data)

    @property
    def states_per_map(self) -> int:
        return self.uniform_states + self.end_states


def start_steps(num_steps: np.ndarray, dt: float, cfg: DaggerConfig, rng: np.random.Generator) -> np.ndarray:
    """Rollout steps [B, S] whose states become expert starts (see the module docstring)."""
    b = len(num_steps)
    out = [rng.integers(0, num_steps + 1) for _ in range(cfg.uniform_states)]  # the end included
    lo, hi = (int(round(s / dt)) for s in cfg.before_end)
    for _ in range(cfg.end_states):
        out.append(np.maximum(num_steps - rng.integers(lo, hi + 1, size=b), 0))
    return np.stack(out, axis=1)


def policy_instances(policy, maps: list[Instance], cfg: DaggerConfig, rcfg: RolloutConfig,
                     seed: int) -> tuple[list[Instance], dict]:
    """Instances that start where the policy went; returns them and rollout counts."""
    rng = np.random.default_rng([seed, 29])
    out: list[Instance] = []
    counts = outcome_counts(len(maps))
    for part in rollout_in_batches(policy, maps, rcfg, cfg.rollout_batch):
        chunk, res = part.maps, part.result
        states = np.asarray(res.states, np.float64)[: len(chunk)]
        steps = np.asarray(res.num_steps)[: len(chunk)]
        add_outcomes(counts, res, len(chunk))
        failed = ~np.asarray(res.success)[: len(chunk)]
        for m, (inst, ks) in enumerate(zip(chunk, start_steps(steps, rcfg.dt, cfg, rng))):
            if cfg.only_failed and not failed[m]:
                continue
            for k in ks:
                out.append(dataclasses.replace(inst, starts=states[m, k].copy(), name=f"{inst.name}_t{int(k):04d}"))
    return out, counts


def _settings(cfg: DaggerConfig, steer_digest: str) -> dict:
    s = json.loads(json.dumps(dataclasses.asdict(cfg)))
    s["steer_params_sha256"] = steer_digest
    return s


def _digest(head) -> str:
    h = hashlib.sha256()
    for leaf in jax.tree.leaves(head.fn):
        h.update(np.asarray(leaf).tobytes())
    return h.hexdigest()[:16]


def build_dagger(steer: str, out_dir: str, cfg: DaggerConfig, workers: int = 1, progress: bool = True) -> dict:
    head = load_head(steer, "steer")
    if head.obs_cfg != cfg.data.obs:
        cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, obs=head.obs_cfg))
    settings = _settings(cfg, _digest(head))
    defaults = _settings(DaggerConfig(), settings["steer_params_sha256"])
    guard_settings(out_dir, settings, "DAgger data", older=defaults)
    shard_dir = os.path.join(out_dir, "shards")
    existing = {os.path.splitext(os.path.basename(p))[0]: p for p in list_shards(shard_dir)}
    rcfg = RolloutConfig(obs=head.obs_cfg, safety=SafetyConfig() if cfg.safety else None)
    per = cfg.data.maps_per_shard
    t0 = time.perf_counter()
    jobs, rollouts, total = [], {}, 0
    for n in cfg.robots:
        for d in cfg.densities:
            tag = config_tag(n, d)
            def names_for(count: int) -> list[str]:
                return [f"dagger_{tag}_{a:06d}-{min(a + per, count):06d}" for a in range(0, count, per)]

            # Without only_failed the start count is known before the rollouts (which are then skipped).
            if not cfg.only_failed and all(nm in existing for nm in names_for(cfg.maps * cfg.states_per_map)):
                continue
            maps = generate_maps(n, d, cfg.maps, cfg.seed, placement=cfg.data.placement)
            starts, rollouts[tag] = policy_instances(head.fn, maps, cfg, rcfg, cfg.seed)
            names = names_for(len(starts))
            for nm, a in zip(names, range(0, len(starts), per)):
                if nm not in existing:
                    jobs.append((ShardSpec(nm, n, d, a, min(a + per, len(starts))), starts[a:a + per]))
                    total += len(jobs[-1][1])
    rollout_seconds = time.perf_counter() - t0
    run_maps, run_points = write_expert_shards(shard_dir, jobs, total, cfg.data, workers, progress, existing,
                                               desc="expert from policy states")
    seconds = time.perf_counter() - t0
    manifest = {
        "settings": settings, "policy_rollouts_this_run": rollouts, "rollout_seconds": rollout_seconds,
        "throughput": {"workers": workers, "seconds": seconds, "maps": run_maps, "points": run_points,
                       "maps_per_s": run_maps / seconds if run_maps else 0.0,
                       "points_per_s": run_points / seconds if run_maps else 0.0},
        "stats": aggregate(read_stats(p) for p in list_shards(shard_dir)),
    }
    atomic_write_text(os.path.join(out_dir, "manifest.json"), json.dumps(manifest, indent=1))
    return manifest


@cli_main(ValueError)
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m train.dagger", description=__doc__.split("\n")[0])
    ap.add_argument("--steer", required=True, help="steer workdir or checkpoint whose states are labelled")
    ap.add_argument("--out", metavar="DIR", required=True, help="output folder of the relabelled shards")
    ap.add_argument("--robots", type=int, nargs="+", default=list(DaggerConfig.robots),
                    help="robot counts of the rollout maps")
    ap.add_argument("--density", type=float, nargs="+", default=list(DaggerConfig.densities),
                    help="obstacle densities of the rollout maps")
    ap.add_argument("--maps", type=int, default=DaggerConfig.maps, help="rollout maps per (robots, density)")
    ap.add_argument("--uniform-states", type=int, default=DaggerConfig.uniform_states,
                    help="visited states per rollout at uniform steps")
    ap.add_argument("--end-states", type=int, default=DaggerConfig.end_states,
                    help="visited states per rollout 0.5-4 s before its end")
    ap.add_argument("--safety", default="off", choices=("on", "off"),
                    help="roll the policy out behind the safety layer (off: the raw head, whose failures DAgger relabels)")
    ap.add_argument("--only-failed", action="store_true",
                    help="label only failed rollouts (the states where the policy stalls or is about to crash)")
    ap.add_argument("--before-end", type=float, nargs=2, default=list(DaggerConfig.before_end), metavar=("LO", "HI"),
                    help="seconds before a rollout's end of the end states")
    ap.add_argument("--seed", type=int, default=DaggerConfig.seed, help="seed of the rollout maps")
    ap.add_argument("--placement", default="cells", choices=PLACEMENTS,
                    help="starts and goals of the rollout maps at cell centres or anywhere in free space")
    ap.add_argument("--workers", type=int, default=1, help="expert worker processes (0: in this process)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if args.maps < 1:
        raise InputError(None, "--maps", f"must be >= 1, got {args.maps}")
    if args.uniform_states < 0 or args.end_states < 0 or args.uniform_states + args.end_states < 1:
        raise InputError(None, "--uniform-states", "need >= 0 uniform and end states, at least one in all")
    if args.workers < 0:
        raise InputError(None, "--workers", f"must be >= 0, got {args.workers}")
    cfg = DaggerConfig(robots=tuple(args.robots), densities=tuple(args.density), maps=args.maps,
                       seed=args.seed, uniform_states=args.uniform_states, end_states=args.end_states,
                       safety=args.safety == "on", only_failed=args.only_failed, before_end=tuple(args.before_end))
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, placement=args.placement))
    if not 0 <= cfg.before_end[0] <= cfg.before_end[1]:
        raise InputError(None, "--before-end", f"need 0 <= LO <= HI, got {list(cfg.before_end)}")
    manifest = build_dagger(args.steer, args.out, cfg, args.workers, progress=not args.no_progress)
    for tag, c in manifest["policy_rollouts_this_run"].items():
        print(f"  policy rollouts {tag}: {c['success']}/{c['maps']} succeeded, {c['collision']} collisions")
    print(report(manifest))
    return 0


if __name__ == "__main__":
    sys.exit(main())
