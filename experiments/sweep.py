"""β_s × β_d ablation on one config: heatmaps of success rate, nodes and cost, plus CSV.

``python -m experiments.sweep --beta-s 0 0.25 0.5 0.75 1 --beta-d 0 0.5 1 --robots 4 --density 0.1``

Every grid point plans the same maps in one batched call with both learned heads bound
(each map gets ``--time-limit`` seconds of its own share of the machine, as in
``experiments.evaluate``); the betas are traced planner parameters, so all grid points
share one compiled kernel.
Each grid point's rows go to ``OUT/cells/bs<..>_bd<..>.csv`` (a rerun with the same
settings skips finished points; other settings are refused); ``OUT/sweep.csv`` and
``OUT/heatmaps.png`` are rebuilt at the end.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.generate import EVAL_SEED
from ldh_jax.instances.results import read_results, write_results

from experiments import report
from experiments.cells import plan_options
from experiments.evaluate import EvalConfig, MapSet, check_settings, maps_for
from experiments.tables import budget_of, rate_ci


def point_name(bs: float, bd: float) -> str:
    return f"bs{bs:g}_bd{bd:g}"


def sweep(beta_s, beta_d, cfg: EvalConfig, out: str, progress=True, log=print, heads=None) -> list[dict]:
    from ldh_jax.planner import PlannerConfig, plan_instances
    from ldh_jax.plan import result_rows

    for b in list(beta_s) + list(beta_d):
        if not 0.0 <= b <= 1.0:
            raise InputError(None, "--beta-s/--beta-d", f"betas must lie in [0, 1], got {b}")
    check_settings(cfg, out)  # a rerun with other budgets must not reuse finished points
    n, d = cfg.robots[0], cfg.densities[0]
    cfgname = MapSet(n, d).name
    insts, _ = maps_for(cfg, out, MapSet(n, d))
    if heads is None:
        from ldh_jax.learned import checkpoints as heads_mod

        heads = (heads_mod.load_steer(cfg.steer), heads_mod.load_distance(cfg.distance))
    steer_fn, distance_fn = heads
    rows: list[dict] = []
    for bs in beta_s:
        for bd in beta_d:
            name = point_name(bs, bd)
            path = os.path.join(out, "cells", f"{name}.csv")
            if not os.path.exists(path):
                pc = PlannerConfig(beta_s=float(bs), beta_d=float(bd), capacity=cfg.capacity)
                res = plan_instances(insts, pc, plan_options(cfg, progress), steer_fn=steer_fn,
                                     distance_fn=distance_fn)
                cell = result_rows(insts, res, os.path.join(out, "solutions", name), out, variant=name,
                                   seed=cfg.seed)
                for r in cell:
                    r.update(config=cfgname, beta_s=bs, beta_d=bd)
                write_results(path, cell)
                log(f"[done] {name}: {sum(int(r['success']) for r in cell)}/{len(cell)} solved")
            else:
                log(f"[skip] {name}: done")
            rows += read_results(path)
    write_results(os.path.join(out, "sweep.csv"), rows)
    heatmaps(rows, beta_s, beta_d, os.path.join(out, "heatmaps.png"), title=cfgname)
    return rows


def grid(rows, beta_s, beta_d):
    """Arrays [len(beta_s), len(beta_d)] of success rate, mean nodes, mean cost (solved)."""
    stats = report.cells(rows)
    shape = (len(beta_s), len(beta_d))
    out = {k: np.full(shape, np.nan) for k in ("success_rate", "nodes", "cost")}
    for i, bs in enumerate(beta_s):
        for j, bd in enumerate(beta_d):
            s = next((v for k, v in stats.items() if k[2] == point_name(bs, bd)), None)
            if s:
                out["success_rate"][i, j] = s["success_rate"]
                out["nodes"][i, j] = s["nodes"][0]
                out["cost"][i, j] = s["cost"][0]
    return out


def betas_of(rows) -> tuple[list[float], list[float]]:
    """The grid's beta_s and beta_d values, ascending, as the rows record them."""
    return (sorted({float(r["beta_s"]) for r in rows}), sorted({float(r["beta_d"]) for r in rows}))


def markdown_grid(run_dir: str, link_from: str | None = None) -> str:
    """The README section of a committed sweep folder: budget, success grid with CIs, nodes and cost grids.

    Reads RUN_DIR/sweep.csv and RUN_DIR/settings.json; links RUN_DIR/heatmaps.png.
    """
    path = os.path.join(run_dir, "sweep.csv")
    if not os.path.exists(path):
        raise InputError(path, None, "no such sweep file")
    rows = read_results(path)
    beta_s, beta_d = betas_of(rows)
    g = grid(rows, beta_s, beta_d)
    config = rows[0].get("config", "")
    maps = len({r["map"] for r in rows})
    head = "| β_s \\ β_d | " + " | ".join(f"{b:g}" for b in beta_d) + " |\n|---|" + "---|" * len(beta_d) + "\n"

    def table(cell) -> str:
        return head + "".join(f"| {bs:g} | " + " | ".join(cell(i, j, bs, bd) for j, bd in enumerate(beta_d)) + " |\n"
                              for i, bs in enumerate(beta_s))

    def solved(i, j, bs, bd) -> str:
        rs = [r for r in rows if float(r["beta_s"]) == bs and float(r["beta_d"]) == bd]
        return f"{sum(int(r['success']) for r in rs)}/{len(rs)}: {rate_ci(rs)}" if rs else "–"

    def value(key):
        return lambda i, j, bs, bd: "–" if np.isnan(g[key][i, j]) else f"{g[key][i, j]:.4g}"

    rel = os.path.relpath(os.path.join(run_dir, "heatmaps.png"), link_from or run_dir).replace(os.sep, "/")
    return (f"{config}, {maps} maps, budget: {budget_of(run_dir)}. Rows β_s, columns β_d; β_s = 0.5, β_d = 1 is "
            f"BOTH, β_s = β_d = 0 is NONE.\n\nSolved [95% CI]:\n\n{table(solved)}\nMean nodes (all maps):\n\n"
            f"{table(value('nodes'))}\nMean path cost (solved maps):\n\n{table(value('cost'))}\n"
            f"![β_s × β_d heatmaps of {config}: success rate, nodes, path cost]({rel})\n")


def heatmaps(rows, beta_s, beta_d, path: str, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ldh_jax.instances.viz import save_figure

    g = grid(rows, beta_s, beta_d)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), layout="constrained")
    for ax, (key, label) in zip(axes, (("success_rate", "success rate"), ("nodes", "nodes"), ("cost", "path cost"))):
        im = ax.imshow(g[key], origin="lower", cmap="viridis", aspect="auto")
        ax.set_xticks(range(len(beta_d)), [f"{b:g}" for b in beta_d])
        ax.set_yticks(range(len(beta_s)), [f"{b:g}" for b in beta_s])
        ax.set_xlabel("β_d")
        ax.set_ylabel("β_s")
        ax.set_title(label)
        for (i, j), v in np.ndenumerate(g[key]):
            ax.text(j, i, "–" if np.isnan(v) else f"{v:.3g}", ha="center", va="center", color="w", fontsize=8)
        fig.colorbar(im, ax=ax)
    if title:
        fig.suptitle(title)
    save_figure(fig, path)


@cli_main(ImportError)
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.sweep", description=__doc__.split("\n")[0])
    ap.add_argument("--beta-s", type=float, nargs="+", default=[0, 0.25, 0.5, 0.75, 1],
                    help="beta_s values of the grid")
    ap.add_argument("--beta-d", type=float, nargs="+", default=[0, 0.5, 1], help="beta_d values of the grid")
    ap.add_argument("--robots", type=int, default=4, help="robot count")
    ap.add_argument("--density", type=float, default=0.1, help="obstacle density")
    ap.add_argument("--maps", type=int, default=5, help="held-out maps per cell")
    ap.add_argument("--time-limit", type=float, default=30.0,
                    help="seconds of its own share of the machine per map (map_seconds), as in experiments.evaluate")
    ap.add_argument("--max-iterations", type=int, default=None,
                    help="expansions per map (results identical for a seed on any batch or device count)")
    ap.add_argument("--seed", type=int, default=EVAL_SEED,
                    help="maps and planner RNG (default: held out from training)")
    ap.add_argument("--capacity", type=int, default=50_000, help="tree nodes per map")
    ap.add_argument("--steer", default=None, help="steer checkpoint (default: the shipped head)")
    ap.add_argument("--distance", default=None, help="distance checkpoint (default: the shipped head)")
    ap.add_argument("--devices", type=int, default=None, help="local devices to shard maps over (default: all)")
    ap.add_argument("--out", metavar="DIR", default="runs/sweep", help="output folder (resumable)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = ap.parse_args(argv)
    cfg = EvalConfig(robots=(a.robots,), densities=(a.density,), maps=a.maps, time_limit=a.time_limit,
                     max_iterations=a.max_iterations, seed=a.seed, capacity=a.capacity, steer=a.steer,
                     distance=a.distance, devices=a.devices)
    from ldh_jax.plan import check_devices

    check_devices(cfg.devices)
    rows = sweep(a.beta_s, a.beta_d, cfg, a.out, progress=not a.no_progress)
    g = grid(rows, a.beta_s, a.beta_d)
    print("success rate (rows: beta_s, columns: beta_d)")
    print(np.array2string(g["success_rate"], precision=2))
    print(f"wrote {os.path.join(a.out, 'sweep.csv')} and heatmaps.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
