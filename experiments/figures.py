"""The paper's Fig. 2 style panels: one map, the search tree and path of each variant, and a GIF.

``python -m experiments.figures [MAP.yaml | --robots 4 --density 0.1 --index 0] --out runs/figures``

Each variant plans the map alone (same seed) with its tree kept; ``fig2.png`` shows one
panel per variant (tree edges per robot, solution paths on top), and ``<variant>.gif``
animates every solution found, robots drawn as discs at their true radius.
"""

from __future__ import annotations

import argparse
import os
import sys

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.generate import generate_maps
from ldh_jax.instances.problem import load_instance

VARIANTS = ("NONE", "STEER", "DISTANCE", "BOTH")


def make_figures(inst, out: str, variants=VARIANTS, seed: int = 0, time_limit: float = 30.0,
                 max_iterations: int | None = None, heads=None, capacity: int = 50_000, gif: bool = True,
                 progress: bool = False) -> list[dict]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ldh_jax.instances import viz
    from ldh_jax.planner import PlannerConfig, bind_variant, plan_instances
    from ldh_jax.exact.validator import validate

    if heads is None and any(v != "NONE" for v in variants):
        from ldh_jax.learned import checkpoints as heads_mod

        heads = heads_mod.load_default_heads()
    steer_fn, distance_fn = heads or (None, None)
    cols = min(len(variants), 2)
    rows = -(-len(variants) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 5 * rows), squeeze=False)
    table = []
    for ax, variant in zip(axes.flat, variants):
        b = bind_variant(variant, PlannerConfig(capacity=capacity), steer_fn, distance_fn)
        res = plan_instances([inst], b.config, steer_fn=b.steer_fn, distance_fn=b.distance_fn, seed=seed,
                             time_limit=time_limit, max_iterations=max_iterations, progress=progress)[0]
        if res.solution is not None and not validate(inst, res.solution).valid:
            raise RuntimeError(f"{variant}: solution failed validation")
        status = f"cost {res.cost:.2f}" if res.success else res.reason
        viz.figure(inst, res.solution, tree=(res.tree.states, res.tree.parents, res.nodes), ax=ax,
                   title=f"{variant}: {res.nodes} nodes, {status}")
        if gif and res.solution is not None:
            viz.animate(inst, res.solution, os.path.join(out, f"{variant}.gif"), fps=8)
        table.append(dict(variant=variant, success=res.success, nodes=res.nodes, iterations=res.iterations,
                          cost=res.cost, wall_time=res.wall_time))
    for ax in list(axes.flat)[len(variants):]:
        ax.axis("off")
    fig.suptitle(inst.name)
    viz.save_figure(fig, os.path.join(out, "fig2.png"))
    return table


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.figures", description=__doc__.split("\n")[0])
    ap.add_argument("map", nargs="?", help="an instance file (default: a generated map)")
    ap.add_argument("--robots", type=int, default=4, help="robot count of the map")
    ap.add_argument("--density", type=float, default=0.1, help="obstacle density of the map")
    ap.add_argument("--index", type=int, default=0, help="which generated map of the config")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), help="planner variants, one panel each")
    ap.add_argument("--seed", type=int, default=0, help="map and planner seed")
    ap.add_argument("--time-limit", type=float, default=30.0,
                    help="seconds of its own share of the machine per map (machine-dependent)")
    ap.add_argument("--max-iterations", type=int, default=None,
                    help="expansions per map (results identical for a seed on any batch or device count)")
    ap.add_argument("--out", default="runs/figures", metavar="DIR", help="output folder")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    a = ap.parse_args(argv)
    if a.map:
        inst = load_instance(a.map)
    else:
        inst = generate_maps(a.robots, a.density, a.index + 1, a.seed)[a.index]
    for v in a.variants:
        if v not in VARIANTS:
            raise InputError(None, "--variants", f"unknown variant {v!r} (known: {', '.join(VARIANTS)})")
    table = make_figures(inst, a.out, a.variants, a.seed, a.time_limit, a.max_iterations, progress=not a.no_progress)
    for row in table:
        print(row)
    print(f"wrote {a.out}/fig2.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
