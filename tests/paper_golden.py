"""The paper's four variants, frozen: digests of their trees under an iteration budget.

``python -m tests.paper_golden`` writes ``tests/data/paper_variants.json`` from the current
code; :mod:`tests.test_paper_frozen` plans the same maps again and compares. The file was
written before the policy extensions (``PlannerConfig.extend_steps``) and edge truncation
were added, so the test holds the paper's variants bit for bit to the code before them.

The budget takes the trees past the search-ahead threshold (a prefix of 2048 slots), so the
path that the default CPU engine runs at real sizes is the one frozen.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys

import numpy as np

PATH = os.path.join(os.path.dirname(__file__), "data", "paper_variants.json")
VARIANTS = ("NONE", "STEER", "DISTANCE", "BOTH")
ROBOTS, DENSITY, MAPS = 4, 0.1, 2
ITERATIONS, CAPACITY = 2400, 4096


def tree_digest(tree) -> str:
    """sha256 over a host tree's live nodes (states, times, parents, controls, durations, costs)."""
    h = hashlib.sha256()
    n = int(tree.count)
    for name in ("states", "times", "parents", "controls", "durations", "costs"):
        h.update(np.ascontiguousarray(np.asarray(getattr(tree, name))[:n]).tobytes())
    return h.hexdigest()


def plan_digests(variants=VARIANTS, extra: dict | None = None) -> dict:
    """{variant: [{map, count, iterations, solved, goal_node, digest}]} on the frozen maps."""
    from ldh_jax.generate import EVAL_SEED, generate_maps
    from ldh_jax.learned.checkpoints import load_default_heads
    from ldh_jax.planner import PlannerConfig, PlanOptions, bind_variant, plan_instances

    maps = generate_maps(ROBOTS, DENSITY, MAPS, EVAL_SEED)
    steer, distance = load_default_heads()
    out = {}
    for v in variants:
        b = bind_variant(v, PlannerConfig(capacity=CAPACITY, **(extra or {})), steer, distance)
        res = plan_instances(maps, b.config, PlanOptions(seed=0, max_iterations=ITERATIONS, progress=False),
                             steer_fn=b.steer_fn, distance_fn=b.distance_fn)
        out[v] = [dict(map=r.name, count=r.nodes, iterations=r.iterations, solved=bool(r.success),
                       goal_node=int(r.tree.goal_node), digest=tree_digest(r.tree)) for r in res]
    return out


if __name__ == "__main__":
    digests = plan_digests()
    os.makedirs(os.path.dirname(PATH), exist_ok=True)
    with open(PATH, "w") as f:
        json.dump(digests, f, indent=1)
        f.write("\n")
    print(json.dumps(digests, indent=1))
    sys.exit(0)
