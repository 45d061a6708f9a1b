"""What a policy extension costs against the paper's one-edge step, and what it buys.

``python -m experiments.bench.throughput --sections extend [--robots 4 8 16] --out DIR``

For each robot count, the same held-out maps (evaluation seed, 10% obstacles) are planned
one at a time (B = 1) by each variant under the same per-map time budget. Per variant the
rows give the iteration cost (``map_seconds`` per expansion, compilation apart), the nodes
an iteration adds, and the measure that counts: solved maps per map-second (solved maps
over the summed ``map_seconds`` of all maps, failures included). Time budgets depend on
the machine; the JSON records which one.
"""

from __future__ import annotations

import numpy as np

from ldh_jax.generate import EVAL_SEED, generate_maps

VARIANTS = ("NONE", "BOTH-safe", "BOTH+-safe")  # the plain step, the paper's guided step, the extension


def extend_rows(robots, maps: int = 4, seconds: float = 4.0, variants=VARIANTS, capacity: int = 50_000,
                progress: bool = True) -> list[dict]:
    """One row per (robot count, variant); see the module doc."""
    from experiments.cells import variant_binding
    from ldh_jax.learned.checkpoints import load_default_heads
    from ldh_jax.planner import PlanOptions, plan_instances

    heads = load_default_heads()
    rows = []
    print(f"{'N':>3} {'variant':>11} {'ms/iteration':>13} {'nodes/iteration':>16} {'solved':>7} "
          f"{'map-s':>7} {'solved per map-s':>17} {'compile s':>9}")
    for n in robots:
        insts = generate_maps(n, 0.1, maps, EVAL_SEED)
        for variant in variants:
            b = variant_binding(variant, capacity, lambda: heads)
            res = plan_instances(insts, b.config, PlanOptions(seed=0, time_limit=seconds, batch=1, progress=False,
                                                              keep_trees=False),
                                 steer_fn=b.steer_fn, distance_fn=b.distance_fn)
            its = sum(r.iterations for r in res)
            nodes = sum(r.nodes - 1 for r in res)
            spent = sum(r.map_seconds for r in res)
            solved = sum(r.success for r in res)
            row = dict(N=n, variant=variant, maps=len(res), solved=solved, iterations=its, nodes=nodes,
                       map_seconds=spent, ms_per_iteration=1e3 * spent / max(its, 1),
                       nodes_per_iteration=nodes / max(its, 1), solved_per_map_second=solved / max(spent, 1e-9),
                       compile_s=float(np.max([r.compile_seconds for r in res])), seconds_per_map=seconds)
            rows.append(row)
            print(f"{n:>3} {variant:>11} {row['ms_per_iteration']:>13.3f} {row['nodes_per_iteration']:>16.2f} "
                  f"{solved:>3}/{len(res):<3} {spent:>7.1f} {row['solved_per_map_second']:>17.3f} "
                  f"{row['compile_s']:>9.1f}", flush=True)
    return rows


def extend_markdown(result: dict) -> str:
    """The README table of an ``extend`` section (``result``: the benchmark JSON)."""
    rows = result["extend"]
    lines = [f"Same {rows[0]['maps']} held-out maps per robot count (10% obstacles), B = 1, "
             f"{rows[0]['seconds_per_map']:g} s of each map's own share; {result['machine']}.", "",
             "| robots | variant | ms per iteration | nodes per iteration | ms per node | solved | map-seconds | "
             "solved per map-second |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        per_node = 1e3 * r["map_seconds"] / max(r["nodes"], 1)
        lines.append(f"| {r['N']} | {r['variant']} | {r['ms_per_iteration']:.3f} | {r['nodes_per_iteration']:.2f} | "
                     f"{per_node:.3f} | "
                     f"{r['solved']}/{r['maps']} | {r['map_seconds']:.1f} | {r['solved_per_map_second']:.3f} |")
    return "\n".join(lines) + "\n"
