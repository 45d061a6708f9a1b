"""A decentralized safety layer for double integrators (GLAS's barrier module, in spirit).

``safe_action(obs, u, cfg)`` bends a proposed acceleration ``u`` away from what the robot's
own local observation shows close by: the obstacles (boxes and walls) and the neighbours.
It uses nothing but the observation, so it is decentralized, and it is a pure, jit- and
vmap-able function of (obs, u), differentiable almost everywhere, so a head can be trained
through it.

It keeps the robot able to stop: after this step (Euler, ``dt``), the closing speed ``s'``
toward each observed element must not exceed the speed from which braking at ``A`` still
stops before the margin, in discrete time:

    D(s) = s dt + s^2 / (2 A)  <=  d'          (d': the gap beyond radii and margin after the step)
    =>  s' <= S(d') = -A dt + sqrt(A^2 dt^2 + 2 A d')

The step's position change p' = p + v dt does not depend on the action, so d' and the
direction n' to the element after the step are known, and ``s' = s'_0 + (n' . a) dt`` is
linear in ``a``: each element gives one half-plane ``n' . a <= (S(d') - s'_0) / dt``.
A continuous-time barrier would let a robot cover several centimetres per 0.1 s step past
its bound; this form is exact for the Euler model.

For a box the closest point comes from the observed centre and half-size, and
``A = brake * a_max``. For a neighbour, both robots brake (relative deceleration
``2 A``, both moving by their current velocities this step) and each takes half of the
required change: the same form with half the bound on its own acceleration, assuming the
other does likewise (the reciprocal split of ORCA-style methods).

``a`` is the Euclidean projection of ``u`` onto those half-planes and the disc
``‖a‖ <= a_max``, computed by Dykstra's alternating projections (a fixed number of
rounds, so the cost is static). When the constraints cannot all hold (a crash that no
braking avoids), the result is a compromise; nothing here is trusted for correctness:
every edge is still checked exactly, in rollouts and in the planner.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from ldh_jax.core.distributed import varying
from ldh_jax.exact.dynamics import clip_norm
from ldh_jax.learned.observation import Observation
from ldh_jax.learned.types import SteerFn

_INACTIVE = 1e6  # bound of a constraint that does not bind (not closing, or a padded slot)


@dataclasses.dataclass(frozen=True)
class SafetyConfig:
    radius: float = 0.125  # robot radius, the same for the neighbours [m]
    max_acceleration: float = 0.5  # a_max [m/s^2]
    margin: float = 0.03  # clearance the barrier keeps beyond the radii [m]
    brake: float = 0.5  # share of a_max the barrier plans to brake with
    dt: float = 0.1  # the step the action is held for [s] (the rollout's; planner edges are checked anyway)
    rounds: int = 8  # Dykstra rounds over all sets


def _speed_bound(gap, accel: float, dt: float):
    """Closing speed S(gap) [...] from which Euler braking at ``accel`` stops within ``gap``."""
    gap = jnp.maximum(gap, 0.0)
    return -accel * dt + jnp.sqrt((accel * dt) ** 2 + 2 * accel * gap)


def _unit(d):
    n = jnp.linalg.norm(d, axis=-1, keepdims=True)
    return d / jnp.maximum(n, 1e-9), n[..., 0]


def constraints(obs: Observation, cfg: SafetyConfig):
    """Half-planes n . a <= beta of one observation: normals [..., M, 2], bounds [..., M].

    M = max_obstacles + max_neighbors; padded slots get a bound that never binds.
    """
    accel, dt = cfg.brake * cfg.max_acceleration, cfg.dt
    v = obs.velocity[..., None, :]  # [..., 1, 2]
    # Obstacles, seen from the position after this step: the closest point of the box,
    # from its centre c and half-size hs.
    c, hs = obs.obstacles[..., :2] - v * dt, obs.obstacles[..., 2:]
    n_o, d_o = _unit(jnp.clip(0.0, c - hs, c + hs))
    closing_o = jnp.sum(v * n_o, -1)
    beta_o = (_speed_bound(d_o - cfg.radius - cfg.margin, accel, dt) - closing_o) / dt
    beta_o = jnp.where(obs.obstacle_mask, beta_o, _INACTIVE)
    # Neighbours: relative position and velocity (x^j - x^i); half of the pair's braking each.
    n_v, d_v = _unit(obs.neighbors[..., :2] + obs.neighbors[..., 2:] * dt)
    closing_v = -jnp.sum(obs.neighbors[..., 2:] * n_v, -1)
    beta_v = (_speed_bound(d_v - 2 * cfg.radius - cfg.margin, 2 * accel, dt) - closing_v) / (2 * dt)
    beta_v = jnp.where(obs.neighbor_mask, beta_v, _INACTIVE)
    # Neighbours first: where the sets conflict, the last projections (the boxes) win.
    return jnp.concatenate([n_v, n_o], axis=-2), jnp.concatenate([beta_v, beta_o], axis=-1)


def safe_action(obs: Observation, u: jnp.ndarray, cfg: SafetyConfig = SafetyConfig()) -> jnp.ndarray:
    """Project accelerations u [..., 2] onto the safe set of obs (leading axes [...])."""
    normals, bounds = constraints(obs, cfg)
    m = bounds.shape[-1]

    def project(k, y):
        if k == m:
            return clip_norm(y, cfg.max_acceleration)
        n, b = normals[..., k, :], bounds[..., k]
        excess = jnp.maximum(jnp.sum(n * y, -1) - b, 0.0)
        return y - excess[..., None] * n

    def round_(_, carry):
        x, incr = carry  # incr: Dykstra's correction per set, [m + 1, ..., 2]
        new = []
        for k in range(m + 1):
            y = x + incr[k]
            x = project(k, y)
            new.append(y - x)
        return x, jnp.stack(new)

    u = clip_norm(u, cfg.max_acceleration)
    # varying: under shard_map the loop's fresh corrections vary over the maps, as the projections do.
    x, _ = jax.lax.fori_loop(0, cfg.rounds, round_, varying((u, jnp.zeros((m + 1,) + u.shape, u.dtype))))
    return x


def with_safety(steer_fn: SteerFn, cfg: SafetyConfig = SafetyConfig()) -> SteerFn:
    """H_s followed by the safety layer: still a ``SteerFn`` (obs -> u) for rollouts and planner."""
    return jax.tree_util.Partial(_safe_steer_for(cfg), steer_fn)


@functools.lru_cache(maxsize=None)
def _safe_steer_for(cfg: SafetyConfig):
    """One reused function per config, so a jitted caller compiles once per config."""
    return functools.partial(_safe_steer, cfg)


def _safe_steer(cfg: SafetyConfig, steer_fn, obs: Observation) -> jnp.ndarray:
    return safe_action(obs, steer_fn(obs), cfg)
