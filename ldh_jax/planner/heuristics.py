"""Heuristic roles and the four planner variants.

The planner takes two optional pure functions on padded observations
(:class:`ldh_jax.learned.observation.Observation`, any leading axes ``...``):

* :data:`SteerFn`: ``obs -> u [..., 2]``, H_s, an acceleration per robot toward its
  target (the planner clips it to the robot's bound);
* :data:`DistanceFn`: ``obs -> d [...]``, H_d, a per-robot cost-to-go estimate; the
  planner sums it over robots.

Inside the batched kernel they are called once per step on all maps and robots (and all
K candidates for H_d), so a network sees one large batch. Pass functions that carry
weights as ``jax.tree_util.Partial(apply, params)``: the params are then traced
arguments of the compiled kernel, not constants baked into it, and a new checkpoint with
the same shapes reuses the compiled code.

Variants are bindings of one core loop: a beta setting plus the functions it needs
(:func:`bind_variant`). The analytic heuristics here (a PD steer, the hand-tuned metric
per robot) exercise the heuristic code paths until the learned heads exist.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import jax
import jax.numpy as jnp
from jax.tree_util import Partial

from ldh_jax.learned.guidance import GuidanceConfig
from ldh_jax.learned.observation import Observation
from ldh_jax.learned.safety import behind_layer, with_safety
from ldh_jax.planner.config import PlannerConfig
from ldh_jax.learned.types import DistanceFn, SteerFn

VARIANTS = ("NONE", "STEER", "DISTANCE", "BOTH")  # the paper's
# The project's own, beside them: the same mixing, where an H_s pick rolls the policy out
# for up to PlannerConfig.extend_steps steps (ldh_jax.planner.extend); EXTEND_STEPS when 0.
EXTENDED_VARIANTS = ("STEER+", "BOTH+")
EXTEND_STEPS = 30  # L of the "+" variants: 3 s of policy at 0.1 s a step
EXTEND_GOAL_STEPS = 800  # L_g of the "+" variants, toward the goal: 80 s, the closed loop's horizon


def pd_steer(obs: Observation, kp: float = 1.0, kd: float = 1.0) -> jax.Array:
    """PD law toward the observed target: u = kp * dp + kd * dv, [...] -> [..., 2]."""
    return kp * obs.goal[..., :2] + kd * obs.goal[..., 2:]


def metric_distance(obs: Observation, velocity_weight: float = 0.3) -> jax.Array:
    """Per-robot hand-tuned metric to the target, sqrt(|dp|^2 + (w |dv|)^2): [...] -> [...]."""
    g = obs.goal
    return jnp.sqrt(jnp.sum(g[..., :2] ** 2, -1) + velocity_weight**2 * jnp.sum(g[..., 2:] ** 2, -1))


def analytic_heuristics() -> tuple[SteerFn, DistanceFn]:
    """(PD steer, metric distance), wrapped so they can be passed into jitted code."""
    return Partial(pd_steer), Partial(metric_distance)


@dataclasses.dataclass(frozen=True)
class Binding:
    """What one call of the planner needs for a variant."""

    config: PlannerConfig
    steer_fn: Optional[SteerFn]
    distance_fn: Optional[DistanceFn]


# What a "+" variant binds unless told otherwise (bind_variant's keywords); the paper's variants bind none of it.
EXTENDED_DEFAULTS = {"safety": True, "guidance": True, "perturb": True}


def bind_variant(
    variant: str,
    config: PlannerConfig,
    steer_fn: Optional[SteerFn] = None,
    distance_fn: Optional[DistanceFn] = None,
    *,
    safety: Optional[bool] = None,
    guidance: Optional[bool] = None,
    perturb: Optional[bool] = None,
) -> Binding:
    """Set the betas of ``variant`` and keep only the heuristics it uses.

    BOTH keeps ``config``'s betas (paper: beta_s = 0.5, beta_d = 1.0); STEER zeroes
    beta_d, DISTANCE zeroes beta_s, NONE zeroes both. A function whose beta is zero is
    dropped, so its code path is not even compiled. The paper's four leave ``config`` as it
    is otherwise.

    ``STEER+`` and ``BOTH+`` bind STEER and BOTH with policy extensions
    (``config.extend_steps`` and ``extend_goal_steps``, or :data:`EXTEND_STEPS` and
    :data:`EXTEND_GOAL_STEPS` where they are 0) and, unless the keywords say otherwise
    (:data:`EXTENDED_DEFAULTS`): H_s behind the safety layer (``safety``), guided goal
    extensions (``guidance``: ``config.guidance`` or :class:`GuidanceConfig`'s defaults) and
    perturbations where the tree holds a node's goal rollout (``perturb``). ``python -m
    ldh_jax.plan --variant BOTH+`` is this binding. ``safety`` applies to the paper's variants
    too (default off); ``guidance`` and ``perturb`` need the extensions.
    """
    if variant not in VARIANTS + EXTENDED_VARIANTS:
        raise ValueError(f"unknown variant {variant!r} (known: {', '.join(VARIANTS + EXTENDED_VARIANTS)})")
    extended = variant in EXTENDED_VARIANTS
    chosen = {"safety": safety, "guidance": guidance, "perturb": perturb}
    on = {k: (EXTENDED_DEFAULTS[k] if extended else False) if v is None else v for k, v in chosen.items()}
    for key in ("guidance", "perturb"):
        if on[key] and not extended:
            raise ValueError(f"{key} works on policy extensions: it needs STEER+ or BOTH+, not {variant}")
    if extended:
        config = config.replace(extend_steps=config.extend_steps or EXTEND_STEPS,
                                extend_goal_steps=config.extend_goal_steps or EXTEND_GOAL_STEPS,
                                guidance=(config.guidance or GuidanceConfig()) if on["guidance"] else None,
                                perturb=on["perturb"])
        variant = variant[:-1]
    use_s = variant in ("STEER", "BOTH")
    use_d = variant in ("DISTANCE", "BOTH")
    cfg = config.replace(beta_s=config.beta_s if use_s else 0.0, beta_d=config.beta_d if use_d else 0.0)
    for used, fn, role in ((use_s, steer_fn, "steer_fn"), (use_d, distance_fn, "distance_fn")):
        if used and fn is None:
            raise ValueError(f"variant {variant} needs a {role}")
    steer = steer_fn if use_s and cfg.beta_s > 0 else None
    if steer is not None and on["safety"] and not behind_layer(steer):
        steer = with_safety(steer)
    return Binding(cfg, steer, distance_fn if use_d and cfg.beta_d > 0 else None)


def head_call(config: PlannerConfig, call, *args):
    """``call(fn, *args)``, a head's evaluation; with ``config.invariant_heads``, map by map when
    batched over maps (``sequential_vmap``).

    XLA:CPU's matrix products round differently at other row counts, so a head evaluated on
    a batch of maps at once gives a map other last bits than it gets alone, and its tree can
    then differ. Map by map, a plan does not depend on the batch size or the device count.
    """
    return (jax.custom_batching.sequential_vmap(call) if config.invariant_heads else call)(*args)
