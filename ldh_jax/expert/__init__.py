"""Centralized expert: grid roadmap, CBS with space-time A*, corridor QP refinement (OSQP).

``solve_expert(instance, config)`` returns an :class:`ExpertResult`: the map is *kept* with
a validated joint :class:`~ldh_jax.instances.solution.Solution`, or *dropped* with the reason.
"""

from ldh_jax.expert.refine import RefineConfig
from ldh_jax.expert.solve import DROPPED, KEPT, ExpertConfig, ExpertResult, solve_expert

__all__ = ["DROPPED", "KEPT", "ExpertConfig", "ExpertResult", "RefineConfig", "solve_expert"]
