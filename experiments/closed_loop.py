"""Closed-loop table of steer policies alone, with the controls beside the learned head.

``python -m experiments.closed_loop --out DIR [--maps 100] [--robots 4 8 16] [--density 0.1 0.2]
[--policies learned pd zero] [--safety off on] [--steer CKPT] [--seed S]``

Every (policy, safety layer, robots, density) cell rolls its policy out alone on the same
held-out generated maps (seed :data:`train.rollout.EVAL_SEED`, which no training set
uses), with exact collision checks (:mod:`ldh_jax.learned.policy`). A candidate head is chosen
on other maps (``--seed VALIDATION_SEED``), so that the reported table plays no part in
choosing what ships. Policies:

* ``learned``: the steer head (``--steer``, default: the shipped one);
* ``pd``: the analytic PD law toward the goal (the planner's ``--heuristics analytic``);
* ``zero``: no acceleration at all (a head that only learned to coast).

``DIR/closed_loop.csv`` has one row per cell (success, collisions, timeouts, and a 95%
percentile-bootstrap interval of the success rate over maps); ``DIR/closed_loop.md`` is
the table. Resumable: finished cells are kept and skipped on a rerun with the same
settings (``DIR/settings.json`` refuses others).
"""

from __future__ import annotations

import argparse
import csv
import os
import sys

import jax.numpy as jnp
import numpy as np
from jax.tree_util import Partial
from tqdm import tqdm

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.core.settings import guard_settings
from ldh_jax.generate import PLACEMENTS, VALIDATION_SEED, generate_maps
from ldh_jax.learned.checkpoints import load_head, pretrained_dir
from ldh_jax.planner.heuristics import pd_steer
from ldh_jax.core.fileio import atomic_write_csv, atomic_write_text
from ldh_jax.learned.policy import REASONS, RolloutConfig
from ldh_jax.learned.safety import SafetyConfig
from ldh_jax.generate import EVAL_SEED
from ldh_jax.learned.policy import rollout_instances

FIELDS = ("policy", "safety", "placement", "robots", "density", "maps", "success", "success_rate", "ci_low", "ci_high",
          "collision", "timeout", "mean_time_to_goal")
POLICIES = ("learned", "pd", "zero")


def zero_steer(obs):
    """The trivial control: never accelerate."""
    return jnp.zeros(obs.goal.shape[:-1] + (2,), obs.goal.dtype)


def bootstrap_ci(values: np.ndarray, level: float = 0.95, resamples: int = 2000, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of ``values`` [M] over maps."""
    if len(values) == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = values[rng.integers(0, len(values), (resamples, len(values)))].mean(axis=1)
    return float(np.quantile(means, (1 - level) / 2)), float(np.quantile(means, (1 + level) / 2))


def policy_fn(name: str, steer: str | None):
    if name == "learned":
        return load_head(steer or pretrained_dir("steer"), "steer").fn
    if name == "pd":
        return Partial(pd_steer)
    if name == "zero":
        return Partial(zero_steer)
    raise InputError(None, "--policies", f"unknown policy {name!r} (known: {', '.join(POLICIES)})")


def run_cell(policy, robots: int, density: float, maps: int, safety: bool, cfg: RolloutConfig,
             seed: int = EVAL_SEED, placement: str = "cells") -> dict:
    insts = generate_maps(robots, density, maps, seed, placement=placement)
    rcfg = RolloutConfig(dt=cfg.dt, max_steps=cfg.max_steps, obs=cfg.obs, safety=SafetyConfig() if safety else None)
    res = [r for r, _ in rollout_instances(policy, insts, rcfg)]
    ok = np.array([bool(r.success) for r in res], float)
    reasons = [REASONS[int(r.reason)] for r in res]
    lo, hi = bootstrap_ci(ok)
    times = [int(r.num_steps) * rcfg.dt for r in res if bool(r.success)]
    return {"placement": placement, "robots": robots, "density": density, "maps": maps, "success": int(ok.sum()),
            "success_rate": float(ok.mean()), "ci_low": lo, "ci_high": hi,
            "collision": reasons.count("collision"), "timeout": reasons.count("timeout"),
            "mean_time_to_goal": float(np.mean(times)) if times else float("nan")}


def _read(path: str) -> list[dict]:
    if not os.path.exists(path):
        return []
    with open(path) as fh:
        # Rows written before the placement column are of cell-centre maps.
        return [{**r, "placement": r.get("placement") or "cells"} for r in csv.DictReader(fh)]


def _write(path: str, rows: list[dict]) -> None:
    atomic_write_csv(path, rows, FIELDS)


def table(rows: list[dict]) -> str:
    placed = any(r.get("placement", "cells") != "cells" for r in rows)  # a placement column only when it varies
    lines = ["| robots | density | " + ("placement | " if placed else "") +
             "policy | safety layer | maps | success [95% CI] | collisions | timeouts |",
             "|---|---|" + ("---|" if placed else "") + "---|---|---|---|---|---|"]
    key = lambda r: (int(r["robots"]), float(r["density"]), r.get("placement", "cells"),  # noqa: E731
                     POLICIES.index(r["policy"]), r["safety"])
    for r in sorted(rows, key=key):
        where = f" {r.get('placement', 'cells')} |" if placed else ""
        lines.append(f"| {r['robots']} | {float(r['density']):.0%} |{where} {r['policy']} | {r['safety']} | "
                     f"{r['maps']} | {float(r['success_rate']):.0%} [{float(r['ci_low']):.0%}, "
                     f"{float(r['ci_high']):.0%}] | {r['collision']} | {r['timeout']} |")
    return "\n".join(lines)


def closed_loop_table(out: str, policies, safety, robots, densities, maps: int, steer: str | None = None,
                      progress: bool = True, seed: int = EVAL_SEED, placements=("cells",)) -> list[dict]:
    """Run every missing cell into ``out`` (resumable); return all rows."""
    os.makedirs(out, exist_ok=True)
    head_dir = steer or pretrained_dir("steer")
    # The shipped head is named as such (not by its path), so the folder resumes in any clone.
    settings = {"maps": maps, "seed": seed, "steer": "shipped" if steer is None else os.path.abspath(steer),
                "rollout": {"dt": RolloutConfig.dt, "max_steps": RolloutConfig.max_steps}}
    guard_settings(out, settings, "a closed-loop table")
    csv_path = os.path.join(out, "closed_loop.csv")
    rows = _read(csv_path)
    done = {(r["policy"], r["safety"], int(r["robots"]), float(r["density"]), r["placement"]) for r in rows}
    cells = [(p, s, n, d, w) for n in robots for d in densities for w in placements for p in policies for s in safety
             if (p, s, n, d, w) not in done]
    obs_cfg = load_head(head_dir, "steer").obs_cfg
    cfg = RolloutConfig(obs=obs_cfg)
    fns: dict = {}
    for p, s, n, d, w in tqdm(cells, desc="closed-loop cells", disable=not progress):
        if p not in fns:
            fns[p] = policy_fn(p, steer)
        row = {"policy": p, "safety": s, **run_cell(fns[p], n, d, maps, s == "on", cfg, seed, w)}
        rows.append({k: row[k] for k in FIELDS})
        _write(csv_path, rows)  # after every cell: an interrupt loses at most the cell it was in
    atomic_write_text(os.path.join(out, "closed_loop.md"), table(rows) + "\n")
    return rows


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.closed_loop", description=__doc__.split("\n")[0])
    ap.add_argument("--out", metavar="DIR", required=True, help="output folder (resumable)")
    ap.add_argument("--maps", type=int, default=100, help="held-out maps per (robots, density)")
    ap.add_argument("--robots", type=int, nargs="+", default=[4, 8, 16], help="robot counts")
    ap.add_argument("--density", type=float, nargs="+", default=[0.1, 0.2],
                    help="obstacle densities (share of the 1 m cells)")
    ap.add_argument("--policies", nargs="+", default=list(POLICIES), choices=POLICIES, help="controls to roll out")
    ap.add_argument("--safety", nargs="+", default=["off", "on"], choices=("off", "on"),
                    help="safety-layer settings to run")
    ap.add_argument("--placement", nargs="+", default=["cells"], choices=PLACEMENTS,
                    help="starts and goals at free-cell centres (cells) or anywhere in free space (free)")
    ap.add_argument("--steer", default=None, help="steer checkpoint or workdir (default: the shipped head)")
    ap.add_argument("--seed", type=int, default=EVAL_SEED,
                    help=f"map seed (default {EVAL_SEED}, the reported table's; choose heads on another, e.g. "
                         f"{VALIDATION_SEED}, so that the reported maps play no part in the choice)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if args.maps < 1:
        raise InputError(None, "--maps", f"must be >= 1, got {args.maps}")
    rows = closed_loop_table(args.out, args.policies, args.safety, args.robots, args.density, args.maps,
                             args.steer, progress=not args.no_progress, seed=args.seed, placements=args.placement)
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
