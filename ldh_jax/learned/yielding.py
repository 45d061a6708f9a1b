"""Yielding: robots that block a stalled robot step aside for a while (PIBT's push, in continuous space).

On crowded maps the closed loop rarely collides; it jams. Most robots arrive, and the last
few stand still behind robots already parked on their goals (or facing another robot in a
narrow gap): both sides brake for each other and nobody moves again. A priority order breaks
such standoffs in PIBT (Okumura et al. 2022): the agent with more to do pushes the other one
out of its way. Here, per robot and from what it observes nearby:

* **priority**: how far the robot still has to go (its own shortest path with guidance, else
  the straight distance to its goal), plus a small random offset drawn once per rollout, so
  ties break and two rollouts from the same state need not repeat each other;
* **stalled**: a robot that is not home and whose path length has not fallen by ``progress``
  metres in the last ``stall_steps`` steps;
* **yield**: a robot within ``reach`` (beyond both radii) of a stalled robot of higher
  priority, not yielding already, takes for ``yield_steps`` steps a target ``step`` metres
  away from that robot, turned by a random angle within ±``spread``; afterwards its own
  target again. The stalled robot's clock restarts, so it asks again only if it stays stuck.

The yielding robot's target replaces only its goal input: the observation of neighbours and
obstacles, the safety layer and every exact check are unchanged. The random numbers come
from the caller's key (:func:`init`), so a rollout is a function of its key and a seed gives
the same plans.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class YieldConfig:
    stall_steps: int = 30  # a robot not home that made no progress for this many steps is stalled
    progress: float = 0.1  # progress counts once the path length falls by this much [m]
    reach: float = 0.5  # robots within this gap (beyond both radii) of a stalled robot may yield to it [m]
    step: float = 0.7  # how far a yielding robot's temporary target lies [m]
    spread: float = 1.2  # the target's direction: away from the stalled robot, turned by up to this [rad]
    yield_steps: int = 25  # how long a robot yields [steps]
    jitter: float = 0.2  # random offset of each robot's priority, drawn once per rollout [m]


class YieldState(NamedTuple):
    """Per-robot bookkeeping of one rollout (a loop carry). N robots."""

    key: jax.Array  # the rollout's key
    offset: jax.Array  # [N] priority offsets [m]
    best: jax.Array  # [N] least path length so far [m]
    last: jax.Array  # [N] int32 step of the last progress
    until: jax.Array  # [N] int32 yielding while the step is below this
    target: jax.Array  # [N, 2] the yielding robots' targets [m]


def path_lengths(x: jax.Array, problem, guided: bool) -> jax.Array:
    """Each robot's path length to its goal [N] at x [N, 4]: along its guidance field, or straight."""
    if guided:
        from ldh_jax.learned.guidance import robot_cost_to_go

        return robot_cost_to_go(x, problem)
    return jnp.linalg.norm(x[:, :2] - problem.goal[:, :2], axis=-1)


def init(key: jax.Array, length: jax.Array, cfg: YieldConfig) -> YieldState:
    """The state at a rollout's start: ``length`` [N] each robot's path length there."""
    k_off, key = jax.random.split(key)
    n = length.shape[0]
    offset = cfg.jitter * jax.random.uniform(k_off, (n,), length.dtype)
    zeros = jnp.zeros(n, jnp.int32)
    return YieldState(key, offset, length, zeros, zeros, jnp.zeros((n, 2), length.dtype))


def step(state: YieldState, k: jax.Array, x: jax.Array, length: jax.Array, home: jax.Array, radius: jax.Array,
         cfg: YieldConfig) -> tuple[YieldState, jax.Array, jax.Array]:
    """One step's bookkeeping at step ``k`` and joint state x [N, 4].

    ``length`` [N]: each robot's path length to its goal; ``home`` [N] bool: inside its goal region;
    ``radius`` [N]. Returns (state, yielding [N] bool, targets [N, 2]): where ``yielding``, the
    robot's goal input this step is its target at rest.
    """
    better = length < state.best - cfg.progress
    best = jnp.where(better, length, state.best)
    last = jnp.where(better | home, k, state.last)
    stalled = ~home & (k - last >= cfg.stall_steps)
    prio = length + state.offset
    p = x[:, :2]
    rel = p[:, None, :] - p[None, :, :]  # [N (yielder j), N (stalled i), 2]: p_j - p_i
    gap = jnp.linalg.norm(rel, axis=-1) - radius[:, None] - radius[None, :]
    free = k >= state.until  # not yielding now
    asks = stalled[None, :] & (gap < cfg.reach) & (prio[None, :] > prio[:, None]) & ~jnp.eye(len(p), dtype=bool)
    # Each new yielder steps away from the nearest stalled robot that asks it.
    starts = free & jnp.any(asks, axis=1)
    nearest = jnp.argmin(jnp.where(asks, gap, jnp.inf), axis=1)  # [N]
    away = rel[jnp.arange(len(p)), nearest]
    away = away / jnp.maximum(jnp.linalg.norm(away, axis=-1, keepdims=True), 1e-6)
    key, k_turn = jax.random.split(state.key)
    turn = cfg.spread * (2 * jax.random.uniform(k_turn, (len(p),), p.dtype) - 1)
    c, s = jnp.cos(turn), jnp.sin(turn)
    heading = jnp.stack([c * away[:, 0] - s * away[:, 1], s * away[:, 0] + c * away[:, 1]], axis=-1)
    target = jnp.where(starts[:, None], p + cfg.step * heading, state.target)
    until = jnp.where(starts, k + cfg.yield_steps, state.until)
    # A stalled robot that made someone yield waits a full stall window before it asks again.
    served = jnp.any(asks & starts[:, None], axis=0)
    last = jnp.where(served, k, last)
    yielding = k < until
    return YieldState(key, state.offset, best, last, until, target), yielding, target
