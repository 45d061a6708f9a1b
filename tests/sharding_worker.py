"""Runs in a subprocess with forced CPU devices; plans and rolls out on 1, 2 and 4 of them.

``python tests/sharding_worker.py OUT.pkl`` (XLA_FLAGS must force >= 4 host devices before
JAX starts, hence the subprocess). Writes, per device count, what must not depend on it.
"""

from __future__ import annotations

import os
import pickle
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from ldh_jax.generate import generate_maps  # noqa: E402
from ldh_jax.planner import EngineConfig, PlannerConfig, analytic_heuristics, bind_variant, plan_instances  # noqa: E402
from ldh_jax.instances.problem import stack_problems  # noqa: E402
from ldh_jax.learned.policy import RolloutConfig, make_rollout_fn  # noqa: E402
from ldh_jax.planner.sequential import plan_sequential  # noqa: E402
from planner_cases import easy_instance  # noqa: E402

TREE = ("states", "times", "parents", "controls", "durations", "costs")
SMALL = PlannerConfig(capacity=256)


def summary(results):
    out = []
    for r in results:
        row = {"name": r.name, "success": r.success, "reason": r.reason, "iterations": r.iterations, "nodes": r.nodes,
               "cost": r.cost}
        if r.tree is not None:
            row.update({f: np.asarray(getattr(r.tree, f)) for f in TREE})
        sol = r.solution or r.partial
        if sol is not None:
            row["robots"] = [(np.asarray(t.states), np.asarray(t.actions), np.asarray(t.durations)) for t in sol.robots]
        out.append(row)
    return out


def pd_policy(obs):
    return 0.25 * obs.goal[..., :2] + 1.0 * obs.goal[..., 2:]


def main(path: str) -> None:
    assert jax.local_device_count() >= 4, "force 4 CPU devices with XLA_FLAGS before JAX starts"
    steer, dist = analytic_heuristics()
    both = bind_variant("BOTH", SMALL, steer, dist)
    # 7 maps: not a multiple of 2 or 4 (padding); the easy ones finish at once (re-packing).
    maps = generate_maps(2, 0.1, 4, 0) + [easy_instance(f"easy_{k}") for k in range(3)]
    seq_maps = [easy_instance("seq_easy")] + generate_maps(2, 0.1, 2, 1)  # robot 1 meets robot 0's plan
    roll_maps = generate_maps(2, 0.1, 5, 5)
    roll_cfg = RolloutConfig(dt=0.5, max_steps=40)
    out = {"devices": jax.local_device_count(), "plan": {}, "seq": {}, "roll": {}, "notes": {}}
    for d in (1, 2, 4):
        notes: list[str] = []
        out["plan"][d] = summary(plan_instances(
            maps, both.config, steer_fn=both.steer_fn, distance_fn=both.distance_fn, seed=3, max_iterations=120,
            progress=False, engine=EngineConfig(devices=d), log=notes.append))
        out["notes"][d] = notes
        res = make_rollout_fn(pd_policy, roll_cfg, chunk=20, devices=d)(stack_problems(roll_maps, 8))
        out["roll"][d] = jax.tree.map(np.asarray, res)
    # A team past the unrolled size: the metric's loop over robot blocks, its carry under shard_map.
    from ldh_jax.core.distributed import local_mesh, over_maps
    from ldh_jax.planner.nearest import UNROLL_ROBOTS, block_distance

    rng = np.random.default_rng(0)
    n = UNROLL_ROBOTS + 5
    blocks = rng.normal(size=(8, 4 * n + 1, 300)).astype(np.float32)
    targets = rng.normal(size=(8, n, 4)).astype(np.float32)
    dist = jax.vmap(lambda b, x: block_distance(b, x, 1.0, 0.1, 0.3))
    out["metric"] = {d: np.asarray(jax.jit(over_maps(dist, local_mesh(d)) if d > 1 else dist)(blocks, targets))
                     for d in (1, 4)}
    for d in (1, 2):
        out["seq"][d] = summary(plan_sequential(seq_maps, bind_variant("NONE", SMALL).config, seed=1,
                                                max_iterations=150, progress=False, engine=EngineConfig(devices=d)))
    with open(path, "wb") as fh:
        pickle.dump(out, fh)


if __name__ == "__main__":
    main(sys.argv[1])
