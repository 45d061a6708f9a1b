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

Every robot brings its own radius and a_max (the observation's ``robot`` and
``neighbor_robot``: mixed teams are seen as they are). For a box the closest point comes
from the observed centre and half-size, the gap is beyond the robot's own radius, and
``A_i = brake * a_max_i``. For a neighbour j the gap is beyond ``r_i + r_j``; both robots
brake (relative deceleration ``A_i + A_j``, both moving by their current velocities this
step), and the required change of closing speed is split between them in proportion to
their braking, each assuming the other does its part (the reciprocal split of ORCA-style
methods): robot i takes ``A_i / (A_i + A_j)`` of it, half each for equal robots.

``a`` is the Euclidean projection of ``u`` onto those half-planes and the disc
``‖a‖ <= a_max``, computed by Dykstra's alternating projections (a fixed number of
rounds, so the cost is static). When the constraints cannot all hold (a crash that no
braking avoids), the result is a compromise; nothing here is trusted for correctness:
every edge is still checked exactly, in rollouts and in the planner.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from ldh_jax.core.distributed import varying
from ldh_jax.exact.dynamics import clip_norm
from ldh_jax.learned.observation import Observation
from ldh_jax.learned.types import SteerFn

_INACTIVE = 1e6  # bound of a constraint that does not bind (not closing, or a padded slot)


@dataclasses.dataclass(frozen=True)
class SafetyConfig:
    # Radii and a_max are each robot's own, from the observation (Observation.robot, .neighbor_robot).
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


def _robots(obs: Observation):
    """(own [..., 3], neighbours' [..., K, 3]) (radius, v_max, a_max) of an observation."""
    if obs.robot is None or obs.neighbor_robot is None:
        raise ValueError("the safety layer needs the robots' parameters in the observation (Observation.robot, "
                         "as observe() gives them)")
    return obs.robot, obs.neighbor_robot


def constraints(obs: Observation, cfg: SafetyConfig):
    """Half-planes n . a <= beta of one observation: normals [..., M, 2], bounds [..., M].

    M = max_obstacles + max_neighbors; padded slots get a bound that never binds.
    """
    own, other = _robots(obs)
    radius, accel, dt = own[..., None, 0], cfg.brake * own[..., None, 2], cfg.dt  # [..., 1]
    v = obs.velocity[..., None, :]  # [..., 1, 2]
    # Obstacles, seen from the position after this step: the closest point of the box,
    # from its centre c and half-size hs.
    c, hs = obs.obstacles[..., :2] - v * dt, obs.obstacles[..., 2:]
    n_o, d_o = _unit(jnp.clip(0.0, c - hs, c + hs))
    # A wall is observed as a box of zero size at its closest point, but it is a line: seen from
    # after the step, its closest point moves along it. Its gap after the step is the gap now less
    # the step's motion toward it (a point there would be nearer the robot's path than the line is).
    wall = jnp.all(hs == 0.0, axis=-1)
    n_w, d_w = _unit(obs.obstacles[..., :2])
    n_o = jnp.where(wall[..., None], n_w, n_o)
    d_o = jnp.where(wall, d_w - jnp.sum(v * n_w, -1) * dt, d_o)
    closing_o = jnp.sum(v * n_o, -1)
    beta_o = (_speed_bound(d_o - radius - cfg.margin, accel, dt) - closing_o) / dt
    beta_o = jnp.where(obs.obstacle_mask, beta_o, _INACTIVE)
    # Neighbours: relative position and velocity (x^j - x^i); the pair's braking split by their a_max.
    n_v, d_v = _unit(obs.neighbors[..., :2] + obs.neighbors[..., 2:] * dt)
    closing_v = -jnp.sum(obs.neighbors[..., 2:] * n_v, -1)
    pair = accel + cfg.brake * other[..., 2]  # [..., K] the pair's relative braking
    share = accel / jnp.maximum(pair, 1e-9)
    room = _speed_bound(d_v - radius - other[..., 0] - cfg.margin, pair, dt) - closing_v
    beta_v = jnp.where(obs.neighbor_mask, share * room / dt, _INACTIVE)
    # Neighbours first: where the sets conflict, the last projections (the boxes) win.
    return jnp.concatenate([n_v, n_o], axis=-2), jnp.concatenate([beta_v, beta_o], axis=-1)


def safe_action(obs: Observation, u: jnp.ndarray, cfg: SafetyConfig = SafetyConfig()) -> jnp.ndarray:
    """Project accelerations u [..., 2] onto the safe set of obs (leading axes [...])."""
    normals, bounds = constraints(obs, cfg)
    m = bounds.shape[-1]
    a_max = _robots(obs)[0][..., 2]

    def project(k, y):
        if k == m:
            return clip_norm(y, a_max)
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

    u = clip_norm(u, a_max)
    # varying: under shard_map the loop's fresh corrections vary over the maps, as the projections do.
    x, _ = jax.lax.fori_loop(0, cfg.rounds, round_, varying((u, jnp.zeros((m + 1,) + u.shape, u.dtype))))
    return x


def with_safety(steer_fn: SteerFn, cfg: SafetyConfig = SafetyConfig()) -> SteerFn:
    """H_s followed by the safety layer: still a ``SteerFn`` (obs -> u) for rollouts and planner.

    A plain function is wrapped in a ``Partial`` first, so the wrapper is a pytree whose leaves are
    the head's arrays and a jitted caller compiles once per head architecture and config."""
    if not jax.tree.leaves(steer_fn) or jax.tree.leaves(steer_fn) == [steer_fn]:
        steer_fn = steer_fn if isinstance(steer_fn, jax.tree_util.Partial) else jax.tree_util.Partial(steer_fn)
    return SafeSteer(steer_fn, cfg)


def behind_layer(steer_fn) -> bool:
    """Whether ``steer_fn`` is already behind the layer (a :func:`with_safety` wrapper)."""
    return isinstance(steer_fn, SafeSteer)


@struct.dataclass
class SafeSteer:
    """H_s followed by the safety layer: a ``SteerFn`` and a pytree (the head's arrays its leaves)."""

    steer_fn: SteerFn
    cfg: SafetyConfig = struct.field(pytree_node=False, default=SafetyConfig())

    def __call__(self, obs: Observation) -> jnp.ndarray:
        return safe_action(obs, self.steer_fn(obs), self.cfg)
