"""Sequential (prioritised) planning, the paper's appendix baseline.

Robots are planned one at a time, in index order, each with the same batched RRT (and the
same variant bindings) in its own 4+1-D space. Robot i treats the trajectories already
planned for robots 0..i-1 as moving obstacles, checked exactly in time
(:mod:`ldh_jax.moving`); robots not yet planned are ignored. Each robot must reach its own
goal region, ||x^i - g^i||^2 <= goal_radius (0.2 by default). A map fails as soon as one of
its robots fails. All maps advance together: stage i is one batch of single-robot problems.

The result is a solution with per-robot time grids (robots park after their last state)
and ``goal_mode: per_robot``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Optional, Sequence

import numpy as np

from ldh_jax.moving import from_trajectories
from ldh_jax.planner.config import EngineConfig, PlannerConfig
from ldh_jax.planner.engine import MapResult, plan_batch
from ldh_jax.planner.heuristics import DistanceFn, SteerFn
from ldh_jax.problem import Instance, jax_tree_stack
from ldh_jax.solution import RobotTrajectory, Solution


def robot_instance(inst: Instance, i: int) -> Instance:
    """The single-robot problem of robot i (goal set: its own goal radius)."""
    sel = slice(i, i + 1)
    return dataclasses.replace(
        inst, starts=inst.starts[sel], goals=inst.goals[sel], robot_types=inst.robot_types[sel],
        radius=inst.radius[sel], max_velocity=inst.max_velocity[sel], max_acceleration=inst.max_acceleration[sel],
        name=f"{inst.name}#r{i}",
    )


def _pow2(n: int) -> int:
    return 1 << max(0, (n - 1).bit_length())


def plan_sequential(
    instances: Sequence[Instance],
    config: PlannerConfig = PlannerConfig(),
    *,
    steer_fn: Optional[SteerFn] = None,
    distance_fn: Optional[DistanceFn] = None,
    seed: int = 0,
    time_limit: Optional[float] = None,
    max_iterations: Optional[int] = None,
    batch: int = 100,
    progress: bool = True,
    engine: EngineConfig = EngineConfig(),
) -> list[MapResult]:
    """Plan each map robot by robot. ``time_limit`` bounds the whole call per batch of maps;
    ``max_iterations`` bounds each map's expansions over all its robots together."""
    out: list[Optional[MapResult]] = [None] * len(instances)
    for lo in range(0, len(instances), batch):
        part = list(range(lo, min(lo + batch, len(instances))))
        for i, r in zip(part, _plan_part([instances[i] for i in part], config, steer_fn, distance_fn, seed,
                                         time_limit, max_iterations, progress, engine)):
            out[i] = r
    return out


def _plan_part(insts, config, steer_fn, distance_fn, seed, time_limit, max_iterations, progress, engine):
    t_start = time.perf_counter()
    trajs: list[list[RobotTrajectory]] = [[] for _ in insts]
    failed: dict[int, str] = {}
    iters = [0] * len(insts)
    nodes = [0] * len(insts)
    finish = [math.nan] * len(insts)
    n_max = max(inst.num_robots for inst in insts)
    for i in range(n_max):
        todo = [m for m, inst in enumerate(insts) if m not in failed and i < inst.num_robots]
        if not todo:
            break
        elapsed = time.perf_counter() - t_start
        left = None if time_limit is None else time_limit - elapsed
        if left is not None and left <= 0:
            for m in todo:
                failed[m] = "timeout"
                finish[m] = elapsed
            break
        budget = None if max_iterations is None else [max(0, max_iterations - iters[m]) for m in todo]
        # Moving obstacles: the earlier robots of the same map, padded to shared node counts.
        moving = None
        if i:
            k = _pow2(max(len(t.states) for m in todo for t in trajs[m]))
            moving = jax_tree_stack([from_trajectories(trajs[m], insts[m].radius[:i], max_nodes=k) for m in todo])
        results = plan_batch([robot_instance(insts[m], i) for m in todo], config, steer_fn=steer_fn,
                             distance_fn=distance_fn, seed=seed, time_limit=left,
                             max_iterations=None if budget is None else max(budget), budgets=budget,
                             engine=engine, progress=progress, keep_trees=False, moving=moving)
        for m, res in zip(todo, results):
            iters[m] += res.iterations
            nodes[m] += res.nodes
            if not res.success:
                failed[m] = f"robot {i}: {res.reason}"
                finish[m] = elapsed + res.wall_time
                continue
            r = res.solution.robots[0]
            trajs[m].append(r)
            finish[m] = elapsed + res.wall_time
    out = []
    for m, inst in enumerate(insts):
        ok = m not in failed
        meta = {"planner": "ldh_jax.sequential", "seed": seed, "iterations": iters[m], "nodes": nodes[m]}
        # Robots not planned (after a failure) stay at their starts in the partial plan.
        robots = tuple(trajs[m]) + tuple(
            RobotTrajectory(inst.starts[j:j + 1], np.zeros((0, 2)), np.zeros(0))
            for j in range(len(trajs[m]), inst.num_robots))
        sol = Solution(robots, shared_grid=False, goal_mode="per_robot", success=ok, meta=meta)
        sol = dataclasses.replace(sol, cost=sol.computed_cost)
        out.append(MapResult(
            name=inst.name, n_robots=inst.num_robots, success=ok, reason=failed.get(m, ""), iterations=iters[m],
            nodes=nodes[m], wall_time=finish[m], cost=sol.computed_cost if ok else math.nan,
            makespan=sol.makespan if ok else math.nan, solution=sol if ok else None, tree=None,
            partial=None if ok else sol,
        ))
    return out
