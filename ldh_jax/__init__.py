"""ldh_jax: batched JAX kinodynamic RRT with learned decentralized heuristics.

Layout, each layer importing only those before it (``tests/test_layout.py``):
:mod:`ldh_jax.core` (errors, files, compilation cache, devices) → :mod:`ldh_jax.instances`
(instance, solution and result files) → :mod:`ldh_jax.exact` (the robot model, exact checks and
validators) → :mod:`ldh_jax.learned` (observations, heads, safety layer, closed-loop policy) →
:mod:`ldh_jax.planner` (the batched RRT) and :mod:`ldh_jax.expert` (the centralized expert) → the
commands ``python -m ldh_jax.plan | generate | validate | merge``.

The validator is :func:`ldh_jax.exact.validator.validate`; it is not re-exported here, so that
``python -m ldh_jax.validate`` imports cleanly.
"""

from ldh_jax.exact.dynamics import clip_norm, edge_check, goal_distance_sq, in_goal, propagate
from ldh_jax.core.errors import InputError
from ldh_jax.learned.observation import Observation, ObservationConfig, observe
from ldh_jax.instances.problem import Instance, Problem, load_instance, save_instance, stack_problems, to_problem
from ldh_jax.instances.robots import ROBOT_TYPES, RobotType
from ldh_jax.instances.solution import RobotTrajectory, Solution, load_solution, save_solution
from ldh_jax.planner import (
    VARIANTS, DistanceFn, EngineConfig, MapResult, PlannerConfig, PlanOptions, SteerFn, bind_variant, plan_instances,
)
from ldh_jax.planner.sequential import plan_sequential
from ldh_jax.learned.checkpoints import load_default_heads, load_distance, load_steer

__all__ = [
    "InputError", "Instance", "Observation", "ObservationConfig", "Problem", "ROBOT_TYPES",
    "RobotTrajectory", "RobotType", "Solution", "clip_norm", "edge_check", "goal_distance_sq", "in_goal",
    "load_instance", "load_solution", "observe", "propagate", "save_instance", "save_solution",
    "stack_problems", "to_problem",
    "VARIANTS", "DistanceFn", "EngineConfig", "MapResult", "PlannerConfig", "PlanOptions", "SteerFn", "bind_variant",
    "plan_instances", "plan_sequential", "load_default_heads", "load_distance", "load_steer",
]
