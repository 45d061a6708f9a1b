"""An RRT iteration's random numbers, from its key alone.

The key of iteration k of a map is ``fold_in(map_key, k)`` (:func:`iteration_keys`), so
a map's samples depend only on its own key and iteration count, never on the batch it is
in or the chunk lengths; and the next T iterations' draws can be made
before their steps run (:func:`ldh_jax.planner.ahead.look_ahead`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ldh_jax.planner.config import PlannerConfig
from ldh_jax.instances.problem import Problem


def uniform_disc(key: jax.Array, radius: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """Uniform samples in discs of the given radii: radius [N] -> [*shape, N, 2]."""
    k_r, k_a = jax.random.split(key)
    n = radius.shape[0]
    r = radius * jnp.sqrt(jax.random.uniform(k_r, shape + (n,)))
    a = 2 * jnp.pi * jax.random.uniform(k_a, shape + (n,))
    return jnp.stack([r * jnp.cos(a), r * jnp.sin(a)], axis=-1)


def sample_target(key: jax.Array, problem: Problem, config: PlannerConfig):
    """x_rand [N, 4], t_rand [] and is_goal [] bool.

    Positions are uniform in the workspace, velocities uniform in each robot's velocity
    disc, t uniform in [0, T]; with probability mu the goal replaces the state.
    """
    k_goal, k_p, k_v, k_t = jax.random.split(key, 4)
    n = problem.start.shape[0]
    p = jax.random.uniform(k_p, (n, 2), minval=problem.workspace_min, maxval=problem.workspace_max)
    v = uniform_disc(k_v, problem.max_velocity, ())
    t = config.goal_time * jax.random.uniform(k_t)
    is_goal = jax.random.uniform(k_goal) < config.goal_bias
    x = jnp.where(is_goal, problem.goal, jnp.concatenate([p, v], axis=-1))
    return x, t, is_goal


def iteration_keys(key: jax.Array, iteration) -> jax.Array:
    """The five keys of one iteration: target, pick, dt, steer, mix ([5] keys)."""
    return jax.random.split(jax.random.fold_in(key, iteration), 5)


def step_draws(keys: jax.Array, problem: Problem, config: PlannerConfig, learned: tuple[bool, bool]) -> dict:
    """An iteration's random numbers besides its target, from its :func:`iteration_keys`.

    ``learned``: (steer, distance) heads present; a mixing coin is drawn only for a head that
    is there. :func:`ldh_jax.planner.rrt.expand` draws these itself, or takes them from
    :func:`ldh_jax.planner.ahead.look_ahead`, which draws T iterations' at once: the same
    numbers (the same keys), and on XLA:CPU, whose threefry is a rolled loop of small ops,
    several times cheaper than T separate draws.
    """
    _, k_pick, k_dt, k_steer, k_mix = keys
    draws = {"dt": jax.random.uniform(k_dt, minval=config.dt_min, maxval=config.dt_max),
             "controls": uniform_disc(k_steer, problem.max_acceleration, (config.num_controls,))}
    if learned[0]:
        draws["mix"] = jax.random.uniform(k_mix)
    if learned[1]:
        draws["pick"] = jax.random.uniform(k_pick)
    return draws
