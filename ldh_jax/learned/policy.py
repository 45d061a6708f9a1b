"""Closed-loop simulation of a decentralized steer policy, vmapped over maps.

Every robot observes the scene (:func:`ldh_jax.learned.observation.observe`, with its own goal as
the goal part) and applies ``policy(o^i)`` for one Euler step of ``dt`` seconds. Each joint
step is checked exactly (:func:`ldh_jax.exact.dynamics.edge_check`, swept discs against boxes,
walls and each other). A map succeeds at the first step where every robot is inside its
own goal region, ``‖x^i − g^i‖² ≤ goal_radius`` (the instance's) (the ``per_robot`` goal mode), with no
collision before; it fails on the first colliding edge (``collision``) or at the horizon
(``timeout``). Trajectories are frozen after the end, so ``num_steps`` edges are valid.

Δt defaults to 0.1 s, the expert's own Euler step (``ldh_jax.expert`` refines every
trajectory at a fixed 0.1 s): a label is the acceleration the expert holds for the next
0.1 s, not for the 0.5 s between dataset samples (sampling only decides which states enter
the data). Holding it for 0.1 s is therefore what the labels describe, and it lets the
policy react five times as often. ``--dt 0.5`` is available to compare.

With ``guidance`` (:mod:`ldh_jax.learned.guidance`) each robot's goal input is a waypoint on its
own shortest path home instead of the goal; success is still the goal's.

Before the step the control is projected so that the new velocity stays within v_max
(``v + u dt`` is pulled back onto the speed ball). The projection never increases ‖u‖, so
the acceleration bound still holds; it is the actuator limit any planner applies too.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Callable, ClassVar, Iterator, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.tree_util import Partial

from ldh_jax.core.distributed import local_mesh, over_maps, pad_batch, padded_size, replicate, shard_batch
from ldh_jax.exact.dynamics import STEP_SCREEN, clip_norm, edge_check, goal_distance_sq
from ldh_jax.learned.guidance import GuidanceConfig, timed_fields, waypoints, with_fields
from ldh_jax.core.timing import compile_seconds
from ldh_jax.learned.observation import ObservationConfig, observe
from ldh_jax.instances.problem import Problem
from ldh_jax.learned.safety import SafetyConfig, safe_action
from ldh_jax.learned.types import SteerFn


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    dt: float = 0.1  # seconds per control step (the expert's Euler step)
    max_steps: int = 800  # horizon: 80 s at dt = 0.1
    obs: ObservationConfig = ObservationConfig()
    safety: Optional[SafetyConfig] = None  # the safety layer after the policy (ldh_jax.learned.safety), or none
    guidance: Optional[GuidanceConfig] = None  # waypoints on each robot's shortest path as its goal input, or none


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


class _Carry(NamedTuple):
    x: jnp.ndarray  # [N, 4]
    status: jnp.ndarray  # [] int
    k: jnp.ndarray  # [] int, valid edges so far


def _at_goal(x: jnp.ndarray, problem: Problem) -> jnp.ndarray:
    # The instance's per-robot goal radius (its joint threshold is goal_radius * N).
    return jnp.all(goal_distance_sq(x, problem.goal) <= problem.goal_threshold / problem.num_robots)


def _init(problem: Problem) -> _Carry:
    x0 = problem.start
    status = jnp.where(_at_goal(x0, problem), RolloutResult.SUCCESS, RolloutResult.RUNNING)
    return _Carry(x0, status, jnp.asarray(0, jnp.int32))


def _simulate(policy: SteerFn, problem: Problem, cfg: RolloutConfig, carry: _Carry, length: int):
    """``length`` closed-loop steps from ``carry``: -> carry, states [L, N, 4], controls [L, N, 2]."""
    dt = jnp.asarray(cfg.dt, carry.x.dtype)
    if cfg.guidance is not None and problem.guide is None:
        raise ValueError("RolloutConfig.guidance needs the problem's fields: ldh_jax.learned.guidance.with_fields")

    def step(c: _Carry, _):
        target = problem.goal if cfg.guidance is None else waypoints(c.x, problem.goal, problem, cfg.guidance)
        obs = observe(c.x, target, problem, cfg.obs)
        u = policy(obs)
        if cfg.safety is not None:
            u = safe_action(obs, u, cfg.safety)
        u = safe_control(c.x, u, cfg.dt, problem)
        x1, ok = edge_check(c.x, u, dt, problem, screen=STEP_SCREEN)
        running = c.status == RolloutResult.RUNNING
        advance = running & ok
        reached = jnp.where(_at_goal(x1, problem), RolloutResult.SUCCESS, RolloutResult.RUNNING)
        status = jnp.where(running, jnp.where(ok, reached, RolloutResult.COLLISION), c.status)
        x_next = jnp.where(advance, x1, c.x)
        return _Carry(x_next, status, c.k + advance.astype(jnp.int32)), (x_next, jnp.where(advance, u, 0.0))

    carry, (xs, us) = jax.lax.scan(step, carry, None, length=length)
    return carry, xs, us


def _finish(problem: Problem, carry: _Carry, xs, us) -> RolloutResult:
    status = jnp.where(carry.status == RolloutResult.RUNNING, RolloutResult.TIMEOUT, carry.status)
    states = jnp.concatenate([problem.start[None], xs], axis=0)
    return RolloutResult(states, us, carry.k, status == RolloutResult.SUCCESS, status)


def rollout(policy: SteerFn, problem: Problem, cfg: RolloutConfig = RolloutConfig()) -> RolloutResult:
    """Simulate one map (unbatched ``problem``) for the whole horizon; jit- and vmap-able."""
    carry, xs, us = _simulate(policy, problem, cfg, _init(problem), cfg.max_steps)
    return _finish(problem, carry, xs, us)


def rollout_batch(policy: SteerFn, problems: Problem, cfg: RolloutConfig = RolloutConfig()) -> RolloutResult:
    """Simulate B maps at once: ``problems`` batched [B, ...] -> results with leading [B]."""
    return jax.vmap(lambda p: rollout(policy, p, cfg))(problems)


def as_pytree(policy: SteerFn) -> SteerFn:
    """``policy`` as a jit argument: a plain function becomes a ``Partial`` (the function in its
    tree structure), while heads and ``Partial`` s pass as they are, their arrays as leaves."""
    leaves = jax.tree.leaves(policy)
    return Partial(policy) if len(leaves) == 1 and leaves[0] is policy else policy


def _per_map(fn: Callable, mesh, replicated: tuple[int, ...] = ()) -> Callable:
    """``fn`` vmapped over the maps (leading axis) of every argument but the ``replicated``
    ones, and, with a mesh, run per device on its block of maps."""
    def batched(*args):
        axes = tuple(None if i in replicated else 0 for i in range(len(args)))
        return jax.vmap(fn, in_axes=axes)(*args)

    return batched if mesh is None else over_maps(batched, mesh, replicated)


# Module-level kernels, the policy an argument: every call with the same shapes, head
# architecture and settings reuses one compiled kernel (a new closure per call would compile anew).
@functools.partial(jax.jit, static_argnames=("mesh",))
def _init_maps(problems: Problem, mesh=None) -> _Carry:
    return _per_map(_init, mesh)(problems)


@functools.partial(jax.jit, static_argnames=("cfg", "length", "mesh"))
def _sim_maps(policy: SteerFn, problems: Problem, carry: _Carry, cfg: RolloutConfig, length: int, mesh=None):
    return _per_map(lambda pol, p, c: _simulate(pol, p, cfg, c, length), mesh, (0,))(policy, problems, carry)


@functools.partial(jax.jit, static_argnames=("mesh",))
def _finish_maps(problems: Problem, carry: _Carry, xs, us, mesh=None) -> RolloutResult:
    return _per_map(_finish, mesh)(problems, carry, xs, us)


def make_rollout_fn(policy: SteerFn, cfg: RolloutConfig = RolloutConfig(), chunk: int = 100,
                    devices: Optional[int] = None):
    """``problems [B, ...] -> RolloutResult [B]``, the same as :func:`rollout_batch`.

    It simulates ``chunk`` steps per jitted call and stops once no map is still running
    (most end long before the horizon); the rest of the horizon is filled with the frozen
    final states and zero controls, exactly what the full scan would produce.

    ``devices`` local devices (default: all) share the map axis (:mod:`ldh_jax.core.distributed`):
    the batch is padded to a multiple of their count with copies of map 0, each device
    simulates its own block, and the padding is cut off the results.
    """
    mesh = local_mesh(devices)
    policy = replicate(as_pytree(policy), mesh)  # e.g. a head restored onto device 0
    lengths = [chunk] * (cfg.max_steps // chunk) + ([cfg.max_steps % chunk] if cfg.max_steps % chunk else [])
    init = functools.partial(_init_maps, mesh=mesh)
    sims = {n: functools.partial(_sim_maps, policy, cfg=cfg, length=n, mesh=mesh) for n in set(lengths)}
    finish = functools.partial(_finish_maps, mesh=mesh)

    def run(problems: Problem) -> RolloutResult:
        b = problems.start.shape[0]
        if cfg.guidance is not None and problems.guide is None:
            problems = with_fields(problems, cfg.guidance)
        if mesh is not None:
            problems = shard_batch(pad_batch(problems, padded_size(b, mesh)), mesh)
        else:  # committed like the head's parameters, so every chunk's call sees the same argument placement
            problems = jax.device_put(problems, jax.local_devices()[0])
        carry = init(problems)
        xs, us, done = [], [], 0
        for n in lengths:
            carry, x, u = sims[n](problems, carry)
            xs.append(x)
            us.append(u)
            done += n
            if not np.any(np.asarray(carry.status) == RolloutResult.RUNNING):  # on the host: nothing to compile
                break
        rest = cfg.max_steps - done
        if rest:
            xs.append(jnp.repeat(carry.x[:, None], rest, axis=1))
            us.append(jnp.zeros(us[-1].shape[:1] + (rest,) + us[-1].shape[2:], us[-1].dtype))
        out = finish(problems, carry, jnp.concatenate(xs, axis=1), jnp.concatenate(us, axis=1))
        return out if out.num_steps.shape[0] == b else jax.tree.map(lambda a: a[:b], out)

    return run


def cost_to_go(controls: jnp.ndarray, num_steps: jnp.ndarray, dt: float) -> jnp.ndarray:
    """Per-robot Σ_{t'≥t} ‖u_t'‖² dt to the end of the trajectory: [T, N, 2] -> [T, N].

    Steps at or after ``num_steps`` are zero (controls are zero there).
    """
    c = jnp.sum(controls**2, axis=-1) * dt  # [T, N]
    return jnp.flip(jnp.cumsum(jnp.flip(c, 0), axis=0), 0)


@dataclasses.dataclass(frozen=True)
class RolloutBatch:
    """One batch of :func:`rollout_in_batches`: maps ``[first, first + len(maps))`` of its input."""

    first: int
    maps: list  # the batch's instances (the padding not included)
    problems: Problem  # [size] as rolled out (fields included with guidance); the last map repeats past len(maps)
    result: RolloutResult  # [size], cut the padding with [:len(maps)]
    seconds: np.ndarray  # [len(maps)] each map's own share: its fields, and the batch's run less compilation over its maps


def rollout_in_batches(policy: SteerFn, maps: Sequence, cfg: RolloutConfig = RolloutConfig(), batch: int = 128,
                       rollout_fn: Optional[Callable] = None) -> Iterator[RolloutBatch]:
    """Roll ``policy`` out on ``maps`` (one robot count) ``batch`` at a time, one compiled shape.

    The last batch is padded with copies of its last map. A map's ``seconds`` are its own share of the
    machine, as the planner counts them: its guidance fields, and its batch's run less any
    compilation in it, over the batch's maps. ``rollout_fn``: a :func:`make_rollout_fn` of
    ``policy`` and ``cfg`` to reuse.
    """
    from ldh_jax.instances.problem import stack_problems

    if not maps:
        return
    if len({m.num_robots for m in maps}) != 1:
        raise ValueError("rollout_in_batches needs one robot count; rollout_instances groups maps by it")
    fn = rollout_fn or make_rollout_fn(policy, cfg)
    cap = max(1, max(m.num_obstacles for m in maps))
    size = min(batch, len(maps))
    for first in range(0, len(maps), batch):
        chunk = list(maps[first:first + batch])
        padded = chunk + [chunk[-1]] * (size - len(chunk))
        probs = stack_problems(padded, cap, host=True)
        fields = np.zeros(size)
        if cfg.guidance is not None:
            probs, fields = timed_fields(probs, cfg.guidance)
        t0, w0 = time.perf_counter(), time.time()
        res = jax.block_until_ready(fn(probs))
        run = max(0.0, time.perf_counter() - t0 - compile_seconds(w0, time.time()))
        yield RolloutBatch(first, chunk, probs, res, fields[:len(chunk)] + run / len(chunk))


def rollout_instances(policy: SteerFn, instances: Sequence, cfg: RolloutConfig = RolloutConfig(),
                      batch: int = 64) -> list[tuple[RolloutResult, float]]:
    """Roll out instances of any robot counts, batched per count (:func:`rollout_in_batches`).

    Returns one (RolloutResult as numpy, the map's seconds) per instance, in input order.
    """
    by_n: dict[int, list[int]] = {}
    for k, inst in enumerate(instances):
        by_n.setdefault(inst.num_robots, []).append(k)
    fn = make_rollout_fn(policy, cfg)
    out: list = [None] * len(instances)
    for _, idx in sorted(by_n.items()):
        for part in rollout_in_batches(policy, [instances[k] for k in idx], cfg, batch, fn):
            res = jax.device_get(part.result)
            for j in range(len(part.maps)):
                out[idx[part.first + j]] = (jax.tree.map(lambda a: a[j], res), float(part.seconds[j]))
    return out


def outcome_counts(maps: int) -> dict:
    """Rollout counts of ``maps`` maps, filled by :func:`add_outcomes`: {"maps", "success", "collision", "timeout"}."""
    return {"maps": maps, "success": 0, "collision": 0, "timeout": 0}


def add_outcomes(counts: dict, res: RolloutResult, n: int) -> None:
    """Add the outcomes of the first ``n`` rollouts of a batch (the rest is padding) to ``counts``."""
    reason = np.asarray(res.reason)[:n]
    counts["success"] += int(np.sum(np.asarray(res.success)[:n]))
    counts["collision"] += int(np.sum(reason == RolloutResult.COLLISION))
    counts["timeout"] += int(np.sum(reason == RolloutResult.TIMEOUT))
