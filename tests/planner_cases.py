"""Tiny hand-made instances shared by the planner tests."""

from __future__ import annotations

import numpy as np

from ldh_jax.instances.problem import Instance
from ldh_jax.instances.robots import DEFAULT_GOAL_RADIUS, ROBOT_TYPES

DBCBS = "/work/shared/benchmarks/db-cbs"
SWAP2 = f"{DBCBS}/swap2_double_integrator.yaml"


def make_instance(starts, goals, boxes=(), size=(4.0, 4.0), robot="double_integrator", name="tiny") -> Instance:
    """An instance from start/goal rows [x, y, vx, vy] and boxes (x0, y0, x1, y1)."""
    rt = ROBOT_TYPES[robot]
    starts, goals = np.asarray(starts, float), np.asarray(goals, float)
    n = len(starts)
    boxes = np.asarray(boxes, float).reshape(-1, 4)
    return Instance(
        workspace_min=np.zeros(2), workspace_max=np.asarray(size, float),
        box_lo=boxes[:, :2], box_hi=boxes[:, 2:], starts=starts, goals=goals,
        robot_types=(robot,) * n, radius=np.full(n, rt.radius), max_velocity=np.full(n, rt.max_velocity),
        max_acceleration=np.full(n, rt.max_acceleration), goal_radius=DEFAULT_GOAL_RADIUS, name=name,
    )


def easy_instance(name="easy") -> Instance:
    """Two robots whose goals are 0.1 m from their starts: solved within a few expansions."""
    return make_instance([[1, 1, 0, 0], [3, 3, 0, 0]], [[1.1, 1, 0, 0], [3, 3.1, 0, 0]],
                         boxes=[(1.5, 1.5, 2.5, 2.5)], name=name)
