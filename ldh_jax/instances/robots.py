"""Robot types: disc-shaped 2-D double integrators with norm bounds."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class RobotType:
    name: str
    radius: float  # disc radius [m]
    max_velocity: float  # bound on ||v|| [m/s]
    max_acceleration: float  # bound on ||a|| [m/s^2]


ROBOT_TYPES: dict[str, RobotType] = {
    # The paper's robot (Xie et al.).
    "double_integrator": RobotType("double_integrator", 0.125, 0.5, 0.5),
    # db-CBS's 2-D double integrator (IMRCLab/db-CBS), bounds read as norms.
    "double_integrator_0": RobotType("double_integrator_0", 0.15, 0.5, 2.0),
}

# Goal set: sum_i ||x^i - g^i||^2 <= GOAL_RADIUS * N (position and velocity).
# In per-robot mode each robot needs ||x^i - g^i||^2 <= GOAL_RADIUS.
DEFAULT_GOAL_RADIUS = 0.2
