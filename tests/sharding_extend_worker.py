"""Runs in a subprocess with 2 forced CPU devices: plans at a capacity past the search-ahead threshold.

``python tests/sharding_extend_worker.py OUT.json`` (XLA_FLAGS must force >= 2 host devices before
JAX starts). For BOTH+ (analytic heads, policy extensions) and the paper's NONE, the same maps on
1 and 2 devices: writes each map's (success, iterations, nodes, tree digest) per device count.
"""

from __future__ import annotations

import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402

from ldh_jax.generate import generate_maps  # noqa: E402
from ldh_jax.planner import EngineConfig, PlannerConfig, analytic_heuristics, bind_variant, plan_instances  # noqa: E402
from paper_golden import tree_digest  # noqa: E402


def main(path: str) -> None:
    assert jax.local_device_count() >= 2, "force 2 CPU devices with XLA_FLAGS before JAX starts"
    steer, dist = analytic_heuristics()
    maps = generate_maps(4, 0.1, 3, 0)
    out = {}
    for variant, iterations in (("BOTH+", 200), ("NONE", 2400)):
        b = bind_variant(variant, PlannerConfig(capacity=4096), steer, dist)
        for d in (1, 2):
            res = plan_instances(maps, b.config, max_iterations=iterations, progress=False,
                                 engine=EngineConfig(devices=d), steer_fn=b.steer_fn, distance_fn=b.distance_fn)
            out[f"{variant}/{d}"] = [[r.success, r.iterations, r.nodes, tree_digest(r.tree)] for r in res]
    with open(path, "w") as fh:
        json.dump(out, fh)


if __name__ == "__main__":
    main(sys.argv[1])
