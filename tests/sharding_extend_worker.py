"""Runs in a subprocess with 2 forced CPU devices: plans at a capacity past the search-ahead threshold.

``python tests/sharding_extend_worker.py OUT.json`` (XLA_FLAGS must force >= 2 host devices before
JAX starts). The same maps on 1 and 2 devices: BOTH+ (analytic heads, H_s behind the safety layer,
policy extensions) at capacity 4096, and the paper's NONE and BOTH (the shipped heads) at the default
capacity, where the search-ahead pass and the heads' encoding cache run. Writes each map's (success, iterations,
nodes, tree digest) per device count, whether the learned trees held encoding caches, and the
shipped steer head's rollouts on 1 and 2 devices.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from ldh_jax.learned import checkpoints as heads  # noqa: E402
from ldh_jax.generate import generate_maps  # noqa: E402
from ldh_jax.instances.problem import stack_problems  # noqa: E402
from ldh_jax.learned.policy import RolloutConfig, make_rollout_fn  # noqa: E402
from ldh_jax.learned.safety import SafetyConfig, with_safety  # noqa: E402
from ldh_jax.planner import EngineConfig, PlannerConfig, analytic_heuristics, bind_variant, plan_instances  # noqa: E402
from ldh_jax.planner.engine import call_length  # noqa: E402
from ldh_jax.planner.rrt import cacheable  # noqa: E402
from paper_golden import tree_digest  # noqa: E402


TIME_LIMIT = 2.0  # seconds of each map's share in the timed BOTH+ run: ample, so that no cap binds


def main(path: str) -> None:
    assert jax.local_device_count() >= 2, "force 2 CPU devices with XLA_FLAGS before JAX starts"
    steer, dist = analytic_heuristics()
    maps = generate_maps(4, 0.1, 3, 0)
    out = {}
    # BOTH+ with H_s behind the safety layer and perturbations (evaluate's BOTH+-safe-perturb): its Dykstra
    # loop runs inside the extensions under shard_map.
    # Each case compiles only the kernels it is about (one per device count and search mode): BOTH+
    # never re-packs (tests/test_sharding.py re-packs over devices), and BOTH searches ahead from its
    # first step (NONE covers the step-by-step scan over the default capacity's tiles, sharded).
    cases = [("BOTH+", 200, PlannerConfig(capacity=4096), (with_safety(steer), dist), maps, dict(bucket_ratio=1)),
             ("NONE", 2400, PlannerConfig(), (None, None), maps, {}),
             # Two maps that BOTH does not solve in the budget.
             ("BOTH", 3200, PlannerConfig(), (heads.load_steer(), heads.load_distance()), generate_maps(8, 0.2, 3, 0)[::2],
              dict(ahead_min_prefix=0))]
    for variant, iterations, config, (s, h), instances, engine in cases:
        # BOTH+ unguided (guided, these maps end at the first rollout), with the layer and perturbations.
        b = bind_variant(variant, config, s, h, **({"guidance": False} if variant == "BOTH+" else {}))
        for d in (1, 2):
            cached = []
            res = plan_instances(instances, b.config, max_iterations=iterations, progress=False,
                                 engine=EngineConfig(devices=d, **engine), steer_fn=b.steer_fn,
                                 distance_fn=b.distance_fn, log=cached.append)
            out[f"{variant}/{d}"] = [[r.success, r.iterations, r.nodes, tree_digest(r.tree)] for r in res]
            out[f"{variant}/{d}/log"] = cached
        out[f"{variant}/cacheable"] = [s is not None and cacheable(s), h is not None and cacheable(h)]
        if variant == "BOTH+":
            # The same kernel under a time limit on 2 devices: each block's maps get step caps (Ledger.step_caps,
            # budgets [B, 2] sharded as the batch is) once a chunk has written extension nodes.
            res = plan_instances(instances, b.config, time_limit=TIME_LIMIT, progress=False,
                                 engine=EngineConfig(devices=2, **engine), steer_fn=b.steer_fn, distance_fn=b.distance_fn)
            out["BOTH+/timed"] = [[r.success, r.reason, r.map_seconds, r.iterations] for r in res]
            out["BOTH+/steps_per_call"] = call_length(EngineConfig(devices=2), b.config, 4).steps_per_call
    # The shipped steer head's closed loop behind the layer: its parameters a replicated argument of the
    # kernel. The head's batched numerics depend on the batch size, so both runs give each device 4 maps.
    head = heads.load_head(heads.pretrained_dir("steer"), "steer")
    rcfg = RolloutConfig(obs=head.obs_cfg, safety=SafetyConfig(), max_steps=300)
    roll_maps = generate_maps(8, 0.1, 8, 0)
    for d, parts in ((1, (roll_maps[:4], roll_maps[4:])), (2, (roll_maps,))):
        fn = make_rollout_fn(head.fn, rcfg, devices=d)
        res = [fn(stack_problems(part, 8)) for part in parts]
        states = np.concatenate([np.asarray(r.states) for r in res])
        out[f"rollout/{d}"] = [np.concatenate([np.asarray(r.success) for r in res]).tolist(),
                               np.concatenate([np.asarray(r.num_steps) for r in res]).tolist(),
                               hashlib.sha256(states.tobytes()).hexdigest()]
    with open(path, "w") as fh:
        json.dump(out, fh)


if __name__ == "__main__":
    main(sys.argv[1])
