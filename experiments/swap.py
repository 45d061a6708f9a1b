"""The swap example: joint-space planning succeeds where sequential planning is trapped.

``python -m experiments.swap [--variant NONE] [--seed 0] [--out runs/swap]``

Two robots share a one-lane corridor with a single alcove
(``experiments/instances/swap_alcove.yaml``). The joint planner finds the alcove
manoeuvre; the sequential planner plans robot 0 alone, which parks on robot 1's only way
through. Writes ``swap.png`` (both outcomes), ``swap.gif`` (the joint solution),
``swap.md`` (the table) and the validated solution files.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from ldh_jax.core.errors import cli_main
from ldh_jax.core.fileio import atomic_write_text
from ldh_jax.instances.problem import load_instance
from ldh_jax.instances.solution import save_solution
from ldh_jax.exact.validator import validate

INSTANCE = os.path.join(os.path.dirname(__file__), "instances", "swap_alcove.yaml")
ALCOVE_Y = 0.95  # the corridor's ceiling: a centre above it is inside the alcove


def run_swap(out: str, variant: str = "NONE", seed: int = 0, time_limit: float = 120.0,
             max_iterations: int | None = 600_000, heads=None, progress: bool = False) -> list[dict]:
    """Plan the swap with both planners; returns one table row per planner."""
    from ldh_jax.instances import viz
    from ldh_jax.planner import PlannerConfig, PlanOptions, bind_variant, plan_instances
    from ldh_jax.planner.sequential import plan_sequential

    inst = load_instance(INSTANCE)
    steer_fn = distance_fn = None
    if variant != "NONE":
        if heads is None:
            from ldh_jax.learned import checkpoints as heads_mod

            heads = heads_mod.load_default_heads()
        steer_fn, distance_fn = heads
    b = bind_variant(variant, PlannerConfig(capacity=65_536), steer_fn, distance_fn)
    options = PlanOptions(seed=seed, time_limit=time_limit, max_iterations=max_iterations, progress=progress)
    joint = plan_instances([inst], b.config, options, steer_fn=b.steer_fn, distance_fn=b.distance_fn)[0]
    seq = plan_sequential([inst], b.config, options, steer_fn=b.steer_fn, distance_fn=b.distance_fn)[0]

    rows = []
    for name, res in (("joint", joint), ("sequential", seq)):
        row = dict(planner=name, variant=variant, success=res.success, reason=res.reason or "",
                   iterations=res.iterations, nodes=res.nodes, wall_time=round(res.wall_time, 2),
                   cost=res.cost, makespan=res.makespan, uses_alcove=False)
        if res.solution is not None:
            report = validate(inst, res.solution)
            if not report.valid:
                raise RuntimeError(f"{name} solution failed validation: {report.errors[0]}")
            ys = np.concatenate([r.states[:, 1] for r in res.solution.robots])
            row["uses_alcove"] = bool(ys.max() > ALCOVE_Y)
            save_solution(res.solution, os.path.join(out, f"{name}.yaml"))
        rows.append(row)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(8, 5.2))
    tree = (joint.tree.states, joint.tree.parents, joint.nodes) if joint.tree is not None else None
    viz.figure(inst, joint.solution, tree=tree, ax=axes[0],
               title=f"joint {variant}: {'solved' if joint.success else 'failed'} ({joint.nodes} nodes)")
    viz.figure(inst, seq.solution or seq.partial, ax=axes[1],
               title=f"sequential {variant}: {'solved' if seq.success else 'failed: ' + seq.reason}")
    viz.save_figure(fig, os.path.join(out, "swap.png"))
    if joint.solution is not None:
        viz.animate(inst, joint.solution, os.path.join(out, "swap.gif"), fps=8)
    atomic_write_text(os.path.join(out, "swap.md"), table(rows))
    return rows


def table(rows: list[dict]) -> str:
    cols = ("planner", "variant", "success", "reason", "iterations", "nodes", "wall_time", "cost", "makespan",
            "uses_alcove")
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = [f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c]) for c in cols]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.swap", description=__doc__.split("\n")[0])
    ap.add_argument("--variant", default="NONE", choices=("NONE", "STEER", "DISTANCE", "BOTH"),
                    help="joint planner variant")
    ap.add_argument("--seed", type=int, default=0, help="planner RNG seed")
    ap.add_argument("--time-limit", type=float, default=120.0, help="seconds per planner")
    ap.add_argument("--max-iterations", type=int, default=600_000, help="expansions per planner")
    ap.add_argument("--out", default="runs/swap", metavar="DIR", help="output folder")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    a = ap.parse_args(argv)
    rows = run_swap(a.out, a.variant, a.seed, a.time_limit, a.max_iterations, progress=not a.no_progress)
    print(table(rows))
    print(f"wrote {a.out}/swap.png, swap.gif, swap.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
