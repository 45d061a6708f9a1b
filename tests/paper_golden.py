"""The paper's four variants, frozen: their trees under an iteration budget, from the code before the extensions.

``tests/data/paper_variants.json`` holds digests of the trees (written by
``python -m tests.paper_golden`` from the code before the policy extensions,
``PlannerConfig.extend_steps``, and edge truncation were added); ``tests/data/paper_variants_trees.npz``
holds the STEER and BOTH trees themselves, written by ``python -m tests.paper_golden --trees FILE``
with that code (commit 7e81b19) first on ``PYTHONPATH``. :mod:`tests.test_paper_frozen` plans the same
maps again and compares.

Why two forms: NONE and DISTANCE give the same trees bit for bit on every machine seen, but
the steer head's last float bits depend on how XLA compiles the program around it and on
the CPU's vector width (the same code gave other digests on a CPU with AVX2 and no AVX-512
than where the digests were written). So STEER and BOTH are held to the frozen trees in
structure exactly (counts, parents, times, durations) and in their states, controls and costs
within float32 rounding accumulated along a branch (:data:`FLOAT_TOLERANCE`).

The budget takes the trees past the search-ahead threshold (the size class past 1k nodes), so
the path that the default CPU engine runs at real sizes is the one frozen.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os

import numpy as np

PATH = os.path.join(os.path.dirname(__file__), "data", "paper_variants.json")
TREES = os.path.join(os.path.dirname(__file__), "data", "paper_variants_trees.npz")
VARIANTS = ("NONE", "STEER", "DISTANCE", "BOTH")
BIT_EXACT = ("NONE", "DISTANCE")  # no steer head: the same digests on every machine
ROBOTS, DENSITY, MAPS = 4, 0.1, 2
ITERATIONS, CAPACITY = 2400, 4096
FIELDS = ("states", "times", "parents", "controls", "durations", "costs")
EXACT_FIELDS = ("times", "parents", "durations")  # structure and the drawn durations: no head arithmetic
# Seen: up to 8e-5 between the code before and after the extensions on one CPU (a 791-node STEER tree).
FLOAT_TOLERANCE = 5e-4


def tree_digest(tree) -> str:
    """sha256 over a host tree's live nodes (states, times, parents, controls, durations, costs)."""
    h = hashlib.sha256()
    n = int(tree.count)
    for name in FIELDS:
        h.update(np.ascontiguousarray(np.asarray(getattr(tree, name))[:n]).tobytes())
    return h.hexdigest()


def plan_results(variants=VARIANTS, extra: dict | None = None) -> dict:
    """{variant: [MapResult]} on the frozen maps, budget and seed."""
    from ldh_jax.generate import EVAL_SEED, generate_maps
    from ldh_jax.learned.checkpoints import load_default_heads
    from ldh_jax.planner import PlannerConfig, PlanOptions, bind_variant, plan_instances

    maps = generate_maps(ROBOTS, DENSITY, MAPS, EVAL_SEED)
    steer, distance = load_default_heads()
    out = {}
    for v in variants:
        b = bind_variant(v, PlannerConfig(capacity=CAPACITY, **(extra or {})), steer, distance)
        out[v] = plan_instances(maps, b.config, PlanOptions(seed=0, max_iterations=ITERATIONS, progress=False),
                                steer_fn=b.steer_fn, distance_fn=b.distance_fn)
    return out


def digests_of(results: dict) -> dict:
    """{variant: [{map, count, iterations, solved, goal_node, digest}]}."""
    return {v: [dict(map=r.name, count=r.nodes, iterations=r.iterations, solved=bool(r.success),
                     goal_node=int(r.tree.goal_node), digest=tree_digest(r.tree)) for r in res]
            for v, res in results.items()}


def plan_digests(variants=VARIANTS, extra: dict | None = None) -> dict:
    """The digests (:func:`digests_of`) of the frozen plans."""
    return digests_of(plan_results(variants, extra))


def trees_of(results: dict) -> dict:
    """{"VARIANT/map index/field": live nodes' array} of the variants not held bit for bit."""
    out = {}
    for v, res in results.items():
        if v in BIT_EXACT:
            continue
        for i, r in enumerate(res):
            for name in FIELDS:
                out[f"{v}/{i}/{name}"] = np.asarray(getattr(r.tree, name))[: int(r.tree.count)]
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(prog="python -m tests.paper_golden", description=__doc__.split("\n")[0])
    ap.add_argument("--trees", default=None, metavar="FILE", help="also write the STEER and BOTH trees (.npz)")
    a = ap.parse_args()
    results = plan_results()
    digests = digests_of(results)
    os.makedirs(os.path.dirname(PATH), exist_ok=True)
    with open(PATH, "w") as f:
        json.dump(digests, f, indent=1)
        f.write("\n")
    if a.trees:
        np.savez_compressed(a.trees, **trees_of(results))
    print(json.dumps(digests, indent=1))
