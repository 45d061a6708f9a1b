"""Batched kinodynamic RRT with pluggable decentralized heuristics (the paper's Algorithm 1)."""

from ldh_jax.planner.config import NN_SEARCHES, EngineConfig, PlannerConfig, PlanOptions, plan_options
from ldh_jax.planner.engine import MapResult, map_key, plan_batch, plan_instances, solution_of
from ldh_jax.planner.memory import PlannerMemoryError, estimate_memory
from ldh_jax.planner.heuristics import (
    EXTEND_STEPS, EXTENDED_VARIANTS, VARIANTS, Binding, DistanceFn, SteerFn, analytic_heuristics, bind_variant, metric_distance, pd_steer,
)
from ldh_jax.planner.rrt import expand, planning_problem, run_chunk
from ldh_jax.planner.tree import Tree, init_tree, path_to, tier_sizes

__all__ = [
    "Binding", "DistanceFn", "EXTEND_STEPS", "EXTENDED_VARIANTS", "EngineConfig", "NN_SEARCHES", "MapResult", "PlanOptions", "PlannerConfig", "PlannerMemoryError", "SteerFn",
    "Tree", "VARIANTS", "analytic_heuristics", "bind_variant", "estimate_memory", "expand", "init_tree",
    "map_key", "metric_distance", "path_to", "pd_steer", "plan_batch", "plan_instances", "plan_options", "planning_problem",
    "run_chunk", "solution_of", "tier_sizes",
]
