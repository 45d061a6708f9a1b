"""How often the search ahead certifies its lists, on the throughput benchmark's grown trees.

``python -m experiments.bench_ahead [--robots 4,8] [--live 10000,30000] [--passes 40] [--out FILE]``

For each robot count and tree size: the grown tree of the benchmark's first map (plain RRT,
seed 0, from ``--tree-cache``; grown there if missing), and ``--passes`` passes of the
planner's look-ahead (:func:`ldh_jax.planner.ahead.look_ahead`, ``--steps`` targets each, at
iterations 0, steps, 2 steps, ...), for the 1-NN (k = 1: NONE and STEER) and for the K-NN
pre-filter (k = K: DISTANCE and BOTH). A step whose list is not certified scans the whole
tree, so the certified share is how much of the scan the pass saves. Goal targets are
answered by one exact scan per pass (always certified) and are counted apart. The trees
are those of ``experiments.bench_throughput --sections guided``; 1k-node trees are left
out by default because the engine searches step by step under ``ahead_min_prefix`` nodes.
"""

from __future__ import annotations

import argparse
import sys
import functools

import jax
import jax.numpy as jnp
import numpy as np

from experiments.bench_guided import synthetic_trees
from experiments.bench_throughput import ints, machine_description, write_json
from ldh_jax.errors import cli_main
from ldh_jax.generate import generate_maps
from ldh_jax.heads import load_distance, load_steer
from ldh_jax.planner import PlannerConfig, bind_variant
from ldh_jax.planner.config import EngineConfig
from ldh_jax.planner.ahead import look_ahead
from ldh_jax.planner.tree import prefix_for


def certified_share(n: int, live: int, variant: str, passes: int, steps: int, cache_dir: str | None, heads) -> dict:
    """One row: the share of non-goal targets whose list the pass certifies, and the goal share.

    ``cache_dir``: the grown trees' folder; None: uniform valid states (``--trees synthetic``).
    """
    prefix = prefix_for(live + 16 * steps, 2**40, 1024)
    binding = bind_variant(variant, PlannerConfig(capacity=prefix, tier_base=1024), *heads)
    config = binding.config
    k = None if binding.distance_fn is None else config.k_nearest
    maps = generate_maps(n, 0.1, 1, 0)
    trees, problems, keys, _ = synthetic_trees(maps, live, config, (None, None), (False, False), grown=cache_dir)
    one = functools.partial(look_ahead, config=config, k=k, prefix=prefix, steps=steps)
    look = jax.jit(jax.vmap(lambda t, p, key, it: one(t.replace(iterations=it), p, key), in_axes=(0, 0, 0, None)))
    exact, goal = [], []
    for i in range(passes):
        found = look(trees, problems, keys, jnp.int32(i * steps))
        exact.append(np.asarray(found.exact)[0])
        goal.append(np.asarray(found.is_goal)[0])
    exact, goal = np.concatenate(exact), np.concatenate(goal)
    return {"N": n, "live": live, "prefix": prefix, "variant": variant, "trees": "grown" if cache_dir else "synthetic",
            "k": 1 if k is None else int(k), "targets": int(exact.size), "goal_targets": int(goal.sum()),
            "certified_non_goal": float(exact[~goal].mean()) if (~goal).any() else None}


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=ints, default=[4, 8], help="robot counts (comma-separated)")
    ap.add_argument("--live", type=ints, default=[10000, 30000], help="live nodes per tree (comma-separated)")
    ap.add_argument("--passes", type=int, default=40, help="timed passes per point")
    ap.add_argument("--steps", type=int, default=EngineConfig().ahead_steps, help="targets per pass")
    ap.add_argument("--tree-cache", default="runs/bench_trees", help="folder of grown trees (bench_throughput's)")
    ap.add_argument("--trees", default="grown", choices=("grown", "synthetic"),
                    help="trees grown by the planner or synthetic")
    ap.add_argument("--out", default="runs/bench_ahead.json", help="JSON file to write")
    args = ap.parse_args(argv)
    heads = (load_steer(None), load_distance(None))
    rows = []
    print(f"{'N':>3} {'live':>6} {'variant':>9} {'k':>3} {'targets':>8} {'goal':>6} {'certified (non-goal)':>21}")
    cache = args.tree_cache if args.trees == "grown" else None
    for n in args.robots:
        for live in args.live:
            for variant in ("NONE", "DISTANCE"):  # k = 1 and k = K
                r = certified_share(n, live, variant, args.passes, args.steps, cache, heads)
                rows.append(r)
                print(f"{n:>3} {live:>6} {variant:>9} {r['k']:>3} {r['targets']:>8} {r['goal_targets']:>6} "
                      f"{r['certified_non_goal']:>21.4f}", flush=True)
    write_json(args.out, {"machine": machine_description(), "jax": jax.__version__, "steps": args.steps,
                          "passes": args.passes, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
