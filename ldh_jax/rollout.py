"""Closed-loop simulation of a decentralized steer policy, vmapped over maps.

Every robot observes the scene (:func:`ldh_jax.observation.observe`, with its own goal as
the goal part) and applies ``policy(o^i)`` for one Euler step of ``dt`` seconds. Each joint
step is checked exactly (:func:`ldh_jax.dynamics.edge_check`, swept discs against boxes,
walls and each other). A map succeeds at the first step where every robot is inside its
own goal region, ``‖x^i − g^i‖² ≤ goal_radius`` (the instance's) (the ``per_robot`` goal mode), with no
collision before; it fails on the first colliding edge (``collision``) or at the horizon
(``timeout``). Trajectories are frozen after the end, so ``num_steps`` edges are valid.

Δt defaults to 0.5 s, the interval at which the expert data is sampled: the policy was
trained to give the acceleration the expert applies over the next sample interval, so
holding it for 0.5 s is what the labels describe.

Before the step the control is projected so that the new velocity stays within v_max
(``v + u dt`` is pulled back onto the speed ball). The projection never increases ‖u‖, so
the acceleration bound still holds; it is the actuator limit any planner applies too.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, ClassVar

import jax
import jax.numpy as jnp
from flax import struct

from ldh_jax.dynamics import clip_norm, edge_check, goal_distance_sq
from ldh_jax.observation import Observation, ObservationConfig, observe
from ldh_jax.problem import Problem

SteerFn = Callable[[Observation], jnp.ndarray]


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    dt: float = 0.5  # seconds per control step (the data's sampling interval)
    max_steps: int = 160  # horizon: 80 s at dt = 0.5
    obs: ObservationConfig = ObservationConfig()


@struct.dataclass
class RolloutResult:
    """Unbatched shapes; :func:`rollout_batch` prepends the map axis [B]."""

    states: jnp.ndarray  # [T+1, N, 4], frozen after num_steps
    controls: jnp.ndarray  # [T, N, 2], zero after num_steps
    num_steps: jnp.ndarray  # [] int, valid edges
    success: jnp.ndarray  # [] bool
    reason: jnp.ndarray  # [] int, one of REASONS' indices

    RUNNING: ClassVar[int] = 0  # only while simulating
    SUCCESS: ClassVar[int] = 1
    COLLISION: ClassVar[int] = 2
    TIMEOUT: ClassVar[int] = 3


REASONS = ("running", "", "collision", "timeout")  # index = RolloutResult.reason


def safe_control(x: jnp.ndarray, u: jnp.ndarray, dt: float, problem: Problem) -> jnp.ndarray:
    """Clip u [N, 2] to a_max, then project so that ‖v + u dt‖ ≤ v_max."""
    u = clip_norm(u, problem.max_acceleration)
    v = x[:, 2:]
    v1 = clip_norm(v + u * dt, problem.max_velocity)
    return clip_norm((v1 - v) / dt, problem.max_acceleration)


def rollout(policy: SteerFn, problem: Problem, cfg: RolloutConfig = RolloutConfig()) -> RolloutResult:
    """Simulate one map (unbatched ``problem``); jit- and vmap-able."""
    x0 = problem.start
    goal = problem.goal
    dt = jnp.asarray(cfg.dt, x0.dtype)

    # The instance's per-robot goal radius (its joint threshold is goal_radius * N).
    goal_radius = problem.goal_threshold / problem.num_robots

    def at_goal(x):
        return jnp.all(goal_distance_sq(x, goal) <= goal_radius)

    def step(carry, _):
        x, status, k = carry
        u = safe_control(x, policy(observe(x, goal, problem, cfg.obs)), cfg.dt, problem)
        x1, ok = edge_check(x, u, dt, problem)
        running = status == RolloutResult.RUNNING
        advance = running & ok
        new_status = jnp.where(
            running,
            jnp.where(ok, jnp.where(at_goal(x1), RolloutResult.SUCCESS, RolloutResult.RUNNING), RolloutResult.COLLISION),
            status,
        )
        x_next = jnp.where(advance, x1, x)
        u_out = jnp.where(advance, u, 0.0)
        return (x_next, new_status, k + advance.astype(jnp.int32)), (x_next, u_out)

    status0 = jnp.where(at_goal(x0), RolloutResult.SUCCESS, RolloutResult.RUNNING)
    (_, status, k), (xs, us) = jax.lax.scan(step, (x0, status0, jnp.asarray(0, jnp.int32)), None, length=cfg.max_steps)
    status = jnp.where(status == RolloutResult.RUNNING, RolloutResult.TIMEOUT, status)
    states = jnp.concatenate([x0[None], xs], axis=0)
    return RolloutResult(states, us, k, status == RolloutResult.SUCCESS, status)


def rollout_batch(policy: SteerFn, problems: Problem, cfg: RolloutConfig = RolloutConfig()) -> RolloutResult:
    """Simulate B maps at once: ``problems`` batched [B, ...] -> results with leading [B]."""
    return jax.vmap(lambda p: rollout(policy, p, cfg))(problems)


def make_rollout_fn(policy: SteerFn, cfg: RolloutConfig = RolloutConfig()):
    """A jitted ``problems [B, ...] -> RolloutResult [B]`` for a fixed policy and config."""
    return jax.jit(lambda problems: rollout_batch(policy, problems, cfg))


def cost_to_go(controls: jnp.ndarray, num_steps: jnp.ndarray, dt: float) -> jnp.ndarray:
    """Per-robot Σ_{t'≥t} ‖u_t'‖² dt to the end of the trajectory: [T, N, 2] -> [T, N].

    Steps at or after ``num_steps`` are zero (controls are zero there).
    """
    c = jnp.sum(controls**2, axis=-1) * dt  # [T, N]
    return jnp.flip(jnp.cumsum(jnp.flip(c, 0), axis=0), 0)
