"""Closed-loop rollouts of a steer head on instance files, and the held-out evaluation.

``python -m train.rollout MAPS... --out DIR [--steer CKPT]`` simulates every map with the
steer policy alone (default: the shipped head), writes ``DIR/solutions/<map>.yaml``
(``goal_mode: per_robot``; a failed rollout is written up to the failure, with
``success: false``) and ``DIR/results.csv`` (:data:`ldh_jax.instances.results.RESULT_FIELDS`).
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
from typing import Sequence

import numpy as np

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.generate import EVAL_SEED, generate_maps
from ldh_jax.learned.checkpoints import load_head, pretrained_dir
from ldh_jax.instances.problem import load_instance
from ldh_jax.instances.results import write_results
from ldh_jax.learned.policy import REASONS, RolloutConfig, RolloutResult, rollout_instances
from ldh_jax.learned.safety import SafetyConfig
from ldh_jax.instances.solution import Solution, save_solution

EVAL_CONFIGS = ((4, 0.1), (4, 0.2), (8, 0.1), (8, 0.2))


def to_solution(res: RolloutResult, cfg: RolloutConfig, meta: dict) -> Solution:
    k = int(res.num_steps)
    return Solution.from_joint(res.states[: k + 1], res.controls[:k], np.full(k, cfg.dt), success=bool(res.success),
                               goal_mode="per_robot", meta=meta)


def run_files(paths: Sequence[str], out_dir: str, steer: str | None, cfg: RolloutConfig, seed: int = 0) -> list[dict]:
    head = load_head(steer or pretrained_dir("steer"), "steer", cfg.obs)
    instances = [load_instance(p) for p in paths]
    names = [inst.name for inst in instances]
    if len(set(names)) != len(names):
        raise InputError(None, "MAPS", "two instance files share a name; solutions would overwrite each other")
    results = rollout_instances(head.fn, instances, cfg)
    rows = []
    for inst, (res, seconds) in zip(instances, results):
        sol = to_solution(res, cfg, {"planner": "rollout", "variant": "STEER", "steer": head.path, "dt": cfg.dt,
                                     "safety": cfg.safety is not None})
        rel = os.path.join("solutions", f"{inst.name}.yaml")
        save_solution(sol, os.path.join(out_dir, rel))
        rows.append({
            "map": inst.name, "n_robots": inst.num_robots, "variant": "STEER", "planner": "rollout", "seed": seed,
            "success": bool(res.success), "reason": REASONS[int(res.reason)], "iterations": int(res.num_steps),
            "nodes": int(res.num_steps) + 1, "wall_time": seconds, "cost": sol.computed_cost,
            "makespan": sol.makespan, "solution": rel,
        })
    write_results(os.path.join(out_dir, "results.csv"), rows)
    return rows


def closed_loop_eval(policy, maps_per_config: int = 20, seed: int = EVAL_SEED,
                     configs: Sequence[tuple[int, float]] = EVAL_CONFIGS, cfg: RolloutConfig = RolloutConfig()) -> dict:
    """Success rate of the policy alone on generated held-out maps, per (robots, density)."""
    out = {}
    for n, d in configs:
        maps = generate_maps(n, d, maps_per_config, seed)
        res = [r for r, _ in rollout_instances(policy, maps, cfg)]
        reasons = [REASONS[int(r.reason)] or "success" for r in res]
        out[f"n{n}_d{d:g}"] = {
            "robots": n, "density": d, "maps": len(maps),
            "success_rate": float(np.mean([bool(r.success) for r in res])),
            "collision": reasons.count("collision"), "timeout": reasons.count("timeout"),
        }
    return out


def format_eval(table: dict) -> str:
    lines = ["| robots | density | maps | success | collisions | timeouts |", "|---|---|---|---|---|---|"]
    for row in table.values():
        lines.append(f"| {row['robots']} | {row['density']:g} | {row['maps']} | {row['success_rate']:.0%} |"
                     f" {row['collision']} | {row['timeout']} |")
    return "\n".join(lines)


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m train.rollout", description="Closed-loop steer-policy rollouts.")
    ap.add_argument("maps", nargs="+", help="instance files")
    ap.add_argument("--out", metavar="DIR", required=True, help="output folder (solutions, results.csv)")
    ap.add_argument("--steer", default=None, help="steer checkpoint or workdir (default: the shipped head)")
    ap.add_argument("--dt", type=float, default=RolloutConfig.dt, help="control period [s]")
    ap.add_argument("--max-steps", type=int, default=RolloutConfig.max_steps, help="steps before a rollout times out")
    ap.add_argument("--seed", type=int, default=0, help="recorded in results.csv (rollouts are deterministic)")
    ap.add_argument("--safety", default="on", choices=("on", "off"),
                    help="the safety layer between the head and the robots (ldh_jax.learned.safety), as "
                         "experiments.closed_loop runs it (default on)")
    args = ap.parse_args(argv)
    if args.dt <= 0 or args.max_steps < 1:
        raise InputError(None, "--dt/--max-steps", "must be positive")
    head_dir = args.steer or pretrained_dir("steer")
    obs_cfg = load_head(head_dir, "steer").obs_cfg
    cfg = RolloutConfig(dt=args.dt, max_steps=args.max_steps, obs=obs_cfg,
                        safety=SafetyConfig() if args.safety == "on" else None)
    rows = run_files(args.maps, args.out, head_dir, cfg, args.seed)
    ok = sum(r["success"] for r in rows)
    print(f"{ok}/{len(rows)} maps reached the goal; wrote {args.out}/results.csv")
    for reason, group in itertools.groupby(sorted(r["reason"] for r in rows if not r["success"])):
        print(f"  {reason}: {len(list(group))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
