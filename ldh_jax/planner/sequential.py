"""Sequential (prioritised) planning, the paper's appendix baseline.

Robots are planned one at a time, in index order, each with the same batched RRT (and the
same variant bindings) in its own 4+1-D space. Robot i treats the trajectories already
planned for robots 0..i-1 as moving obstacles, checked exactly in time
(:mod:`ldh_jax.exact.moving`); robots not yet planned are ignored. Each robot must reach its own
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

from ldh_jax.exact.moving import from_trajectories
from ldh_jax.planner.config import PlannerConfig, PlanOptions, plan_options
from ldh_jax.planner.engine import MapResult, plan_batch
from ldh_jax.planner.heuristics import DistanceFn, SteerFn
from ldh_jax.instances.problem import Instance, jax_tree_stack
from ldh_jax.instances.solution import RobotTrajectory, Solution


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
    options: Optional[PlanOptions] = None,
    *,
    steer_fn: Optional[SteerFn] = None,
    distance_fn: Optional[DistanceFn] = None,
    **overrides,
) -> list[MapResult]:
    """Plan each map robot by robot, ``options.batch`` maps at a time.

    Every budget is per map over all its robots together: ``time_limit`` bounds the sum of
    the map's shares (``map_seconds``) over its stages, ``max_iterations`` its expansions.
    ``batch_time_limit`` bounds each batch of maps from its start.
    """
    options = plan_options(options, **overrides)
    out: list[Optional[MapResult]] = [None] * len(instances)
    for lo in range(0, len(instances), options.batch):
        part = list(range(lo, min(lo + options.batch, len(instances))))
        for i, r in zip(part, _plan_part([instances[i] for i in part], config, options, steer_fn, distance_fn)):
            out[i] = r
    return out


def _plan_part(insts, config, options: PlanOptions, steer_fn, distance_fn) -> list[MapResult]:
    t_start = time.perf_counter()
    trajs: list[list[RobotTrajectory]] = [[] for _ in insts]
    failed: dict[int, str] = {}
    iters = [0] * len(insts)
    nodes = [0] * len(insts)
    spent = [0.0] * len(insts)  # map_seconds over the stages so far
    compiled = [0.0] * len(insts)
    finish = [math.nan] * len(insts)
    n_max = max(inst.num_robots for inst in insts)
    for i in range(n_max):
        todo = [m for m, inst in enumerate(insts) if m not in failed and i < inst.num_robots]
        if not todo:
            break
        elapsed = time.perf_counter() - t_start
        left = None if options.batch_time_limit is None else options.batch_time_limit - elapsed
        if left is not None and left <= 0:
            for m in todo:
                failed[m] = "timeout"
                finish[m] = elapsed
            break
        budget = None if options.max_iterations is None else [max(0, options.max_iterations - iters[m]) for m in todo]
        seconds = None if options.time_limit is None else [options.time_limit - spent[m] for m in todo]
        # Moving obstacles: the earlier robots of the same map, padded to shared node counts.
        moving = None
        if i:
            k = _pow2(max(len(t.states) for m in todo for t in trajs[m]))
            moving = jax_tree_stack([from_trajectories(trajs[m], insts[m].radius[:i], max_nodes=k) for m in todo])
        stage = dataclasses.replace(options, batch_time_limit=left, keep_trees=False,
                                    max_iterations=None if budget is None else max(budget))
        results = plan_batch([robot_instance(insts[m], i) for m in todo], config, stage, steer_fn=steer_fn,
                             distance_fn=distance_fn, budgets=budget, seconds=seconds, moving=moving)
        for m, res in zip(todo, results):
            iters[m] += res.iterations
            nodes[m] += res.nodes
            spent[m] += res.map_seconds
            compiled[m] += res.compile_seconds
            finish[m] = elapsed + res.wall_time
            if not res.success:
                failed[m] = f"robot {i}: {res.reason}"
                continue
            trajs[m].append(res.solution.robots[0])
    out = []
    for m, inst in enumerate(insts):
        ok = m not in failed
        meta = {"planner": "ldh_jax.planner.sequential", "seed": options.seed, "iterations": iters[m], "nodes": nodes[m]}
        # Robots not planned (after a failure) stay at their starts in the partial plan.
        robots = tuple(trajs[m]) + tuple(
            RobotTrajectory(inst.starts[j:j + 1], np.zeros((0, 2)), np.zeros(0))
            for j in range(len(trajs[m]), inst.num_robots))
        sol = Solution(robots, shared_grid=False, goal_mode="per_robot", success=ok, meta=meta)
        sol = dataclasses.replace(sol, cost=sol.computed_cost)
        out.append(MapResult(
            name=inst.name, n_robots=inst.num_robots, success=ok, reason=failed.get(m, ""), iterations=iters[m],
            nodes=nodes[m], wall_time=finish[m], map_seconds=spent[m], compile_seconds=compiled[m],
            cost=sol.computed_cost if ok else math.nan, makespan=sol.makespan if ok else math.nan,
            solution=sol if ok else None, tree=None, partial=None if ok else sol,
        ))
    return out
