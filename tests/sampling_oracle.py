"""The definitions that :func:`ldh_jax.planner.sampling.iteration_draws` gives bit for bit in fewer chains.

An iteration's five keys and its draws besides the target, one threefry chain per draw: the
test oracle of the planner's draws (tests/test_sampling.py holds the two together).
"""

from __future__ import annotations

import jax

from ldh_jax.instances.problem import Problem
from ldh_jax.planner.config import PlannerConfig
from ldh_jax.planner.sampling import fold_in, split, uniform, uniform_disc


def iteration_keys(key: jax.Array, iteration) -> jax.Array:
    """The five keys of one iteration: target, pick, dt, steer, mix ([5] keys)."""
    return split(fold_in(key, iteration), 5)


def step_draws(keys: jax.Array, problem: Problem, config: PlannerConfig, learned: tuple[bool, bool]) -> dict:
    """An iteration's random numbers besides its target, from its :func:`iteration_keys`, one chain per draw.

    ``learned``: (steer, distance) heads present; a mixing coin is drawn only for a head that
    is there. The definition that :func:`iteration_draws` (the planner's) gives bit for bit in
    fewer chains; tests/test_sampling.py holds the two together.
    """
    _, k_pick, k_dt, k_steer, k_mix = keys
    draws = {"dt": uniform(k_dt, minval=config.dt_min, maxval=config.dt_max),
             "controls": uniform_disc(k_steer, problem.max_acceleration, (config.num_controls,))}
    if learned[0]:
        draws["mix"] = uniform(k_mix)
    if learned[1]:
        draws["pick"] = uniform(k_pick)
    return draws
