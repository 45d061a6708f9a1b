"""An RRT iteration's random numbers, from its key alone.

The key of iteration k of a map is ``fold_in(map_key, k)``, split into five (target, pick, dt,
steer, mix: the definition is ``tests/sampling_oracle.py``'s ``iteration_keys``), so
a map's samples depend only on its own key and iteration count, never on the batch it is
in or the chunk lengths; and the next T iterations' draws can be made
before their steps run (:func:`ldh_jax.planner.ahead.look_ahead`).

The draws are ``jax.random``'s numbers, bit for bit (:func:`split`, :func:`fold_in`,
:func:`uniform`; tests/test_sampling.py holds them to it), from a threefry written out as
one elementwise chain, which XLA compiles several times faster than jax.random's loop.
:func:`iteration_draws` makes all of an iteration's numbers in five such chains, one per
depth of its key tree, where drawing them one by one takes sixteen: the planner's kernels
trace and compile that much less.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ldh_jax.planner.config import PlannerConfig
from ldh_jax.instances.problem import Problem

# Threefry-2x32 (Salmon et al. 2011), 20 rounds: jax.random's hash, with its rotations and key schedule.
_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))
_PARITY = np.uint32(0x1BD11BDA)


def _rotate_left(x: jax.Array, r: int) -> jax.Array:
    return lax.shift_left(x, np.uint32(r)) | lax.shift_right_logical(x, np.uint32(32 - r))


def _threefry(k1: jax.Array, k2: jax.Array, x1: jax.Array, x2: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Threefry-2x32 of the counter pairs (x1, x2) under the key (k1, k2), its 20 rounds written out.

    The same hash as ``jax.random``'s, which XLA:CPU lowers as a rolled loop of five steps: that
    loop (and its 64-bit counter iota) compiles about 5-10 times slower than this one elementwise
    chain, most of all under the batch axes of vmap. The draws below are a planner kernel's
    largest single share of compile time otherwise.
    """
    ks = (k1, k2, k1 ^ k2 ^ _PARITY)
    x1, x2 = x1 + ks[0], x2 + ks[1]
    for i in range(5):
        for r in _ROTATIONS[i % 2]:
            x1 = x1 + x2
            x2 = _rotate_left(x2, r) ^ x1
        x1 = x1 + ks[(i + 1) % 3]
        x2 = x2 + ks[(i + 2) % 3] + np.uint32(i + 1)
    return x1, x2


def _hash_counts(key: jax.Array, count: int) -> tuple[jax.Array, jax.Array]:
    """The hash of the counters 0..count-1 (the high words 0), as jax.random numbers its draws."""
    data = jax.random.key_data(key)
    (b,) = _hash_blocks([((data[0], data[1]), count)])
    return b


def _floats(b: tuple[jax.Array, jax.Array], shape: tuple[int, ...], minval=0.0, maxval=1.0) -> jax.Array:
    """:func:`uniform`'s floats from its counters' hash ``b``."""
    bits = lax.shift_right_logical(b[0] ^ b[1], np.uint32(32 - 23)) | np.uint32(0x3F800000)  # float32 1.0's bits
    floats = (lax.bitcast_convert_type(bits, jnp.float32) - jnp.float32(1.0)).reshape(shape)
    lo = lax.broadcast_to_rank(jnp.asarray(minval, jnp.float32), len(shape))
    hi = lax.broadcast_to_rank(jnp.asarray(maxval, jnp.float32), len(shape))
    return lax.max(lo, floats * (hi - lo) + lo)


def _disc(b_r, b_a, radius: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """:func:`uniform_disc`'s samples from the hashes of its radius and angle keys."""
    r = radius * jnp.sqrt(_floats(b_r, shape))
    a = 2 * jnp.pi * _floats(b_a, shape)
    return jnp.stack([r * jnp.cos(a), r * jnp.sin(a)], axis=-1)


def split(key: jax.Array, num: int = 2) -> jax.Array:
    """``jax.random.split(key, num)``, bit for bit (a typed threefry key; its partitionable form, JAX's default)."""
    b1, b2 = _hash_counts(key, num)
    return jax.random.wrap_key_data(jnp.stack([b1, b2], axis=-1))


def fold_in(key: jax.Array, data) -> jax.Array:
    """``jax.random.fold_in(key, data)`` for a non-negative int32 ``data`` (its high word 0), bit for bit."""
    kd = jax.random.key_data(key)
    b1, b2 = _threefry(kd[0], kd[1], jnp.uint32(0), jnp.asarray(data).astype(jnp.uint32))
    return jax.random.wrap_key_data(jnp.stack([b1, b2]))


def uniform(key: jax.Array, shape: tuple[int, ...] = (), minval=0.0, maxval=1.0) -> jax.Array:
    """``jax.random.uniform(key, shape, float32, minval, maxval)``, bit for bit: the counters of the
    row-major index, 23 random mantissa bits of a float in [1, 2), shifted and scaled."""
    return _floats(_hash_counts(key, math.prod(shape)), shape, minval, maxval)  # one counter for shape ()


def uniform_disc(key: jax.Array, radius: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """Uniform samples in discs of the given radii: radius [N] -> [*shape, N, 2]."""
    k_r, k_a = split(key)
    count = math.prod(shape) * radius.shape[0]
    return _disc(_hash_counts(k_r, count), _hash_counts(k_a, count), radius, shape + radius.shape)


def sample_target(key: jax.Array, problem: Problem, config: PlannerConfig):
    """x_rand [N, 4], t_rand [] and is_goal [] bool.

    Positions are uniform in the workspace, velocities uniform in each robot's velocity
    disc, t uniform in [0, T]; with probability mu the goal replaces the state.
    """
    k_goal, k_p, k_v, k_t = split(key, 4)
    n = problem.start.shape[0]
    p = uniform(k_p, (n, 2), minval=problem.workspace_min, maxval=problem.workspace_max)
    return _target(p, uniform_disc(k_v, problem.max_velocity, ()), uniform(k_t), uniform(k_goal), problem, config)


def _target(p, v, t01, goal01, problem: Problem, config: PlannerConfig):
    """:func:`sample_target`'s x_rand, t_rand, is_goal from its position, velocity and two unit draws."""
    is_goal = goal01 < config.goal_bias
    x = jnp.where(is_goal, problem.goal, jnp.concatenate([p, v], axis=-1))
    return x, config.goal_time * t01, is_goal


def _hash_blocks(blocks: list[tuple[tuple[jax.Array, jax.Array], int]]) -> list[tuple[jax.Array, jax.Array]]:
    """The hashes of the counters 0..count-1 under each (key words, count) block, in one threefry chain.

    Each block is what :func:`_hash_counts` gives for its key: one chain over the concatenated
    counters, each carrying its block's key words, instead of a chain per block.
    """
    k1 = jnp.concatenate([jnp.broadcast_to(kw[0], (c,)) for kw, c in blocks])
    k2 = jnp.concatenate([jnp.broadcast_to(kw[1], (c,)) for kw, c in blocks])
    lo = jnp.concatenate([lax.iota(np.uint32, c) for _, c in blocks])
    b1, b2 = _threefry(k1, k2, jnp.zeros_like(lo), lo)
    ends = np.cumsum([c for _, c in blocks])
    return [(b1[e - c:e], b2[e - c:e]) for e, (_, c) in zip(ends, blocks)]


def _key(b: tuple[jax.Array, jax.Array], j: int) -> tuple[jax.Array, jax.Array]:
    """The words of key j of a :func:`split` whose counters hashed to ``b``."""
    return b[0][j], b[1][j]


def iteration_draws(key: jax.Array, iteration, problem: Problem, config: PlannerConfig,
                    learned: tuple[bool, bool]) -> tuple[jax.Array, jax.Array, jax.Array, dict]:
    """An iteration's target and other random numbers: :func:`sample_target` of its first key and the
    one-draw-per-chain definitions of the others (``tests/sampling_oracle.py``'s ``iteration_keys`` and
    ``step_draws``), bit for bit, in five hash chains.

    Each chain hashes one depth of the iteration's key tree (fold-in; the five keys; their
    splits and single draws; the target's and the controls' draws; the velocity disc's).
    Returns x_rand [N, 4], t_rand [], is_goal [] and the draws' dict.
    """
    n, m = problem.start.shape[0], config.num_controls
    kd = jax.random.key_data(key)
    it = jnp.asarray(iteration).astype(jnp.uint32)
    folded = _threefry(kd[0], kd[1], jnp.uint32(0), it)  # fold_in(key, iteration)
    (five,) = _hash_blocks([(folded, 5)])  # iteration_keys: target, pick, dt, steer, mix
    k_target, k_pick, k_dt, k_steer, k_mix = (_key(five, j) for j in range(5))
    depth3 = [(k_target, 4), (k_dt, 1), (k_steer, 2)] + [(k_mix, 1)] * learned[0] + [(k_pick, 1)] * learned[1]
    target4, dt, steer2, *coins = _hash_blocks(depth3)
    k_goal, k_p, k_v, k_t = (_key(target4, j) for j in range(4))
    depth4 = [(k_p, 2 * n), (k_v, 2), (k_t, 1), (k_goal, 1), (_key(steer2, 0), m * n), (_key(steer2, 1), m * n)]
    p, v2, t, goal, c_r, c_a = _hash_blocks(depth4)
    v_r, v_a = _hash_blocks([(_key(v2, 0), n), (_key(v2, 1), n)])

    p = _floats(p, (n, 2), problem.workspace_min, problem.workspace_max)
    v = _disc(v_r, v_a, problem.max_velocity, (n,))
    x_rand, t_rand, is_goal = _target(p, v, _floats(t, ()), _floats(goal, ()), problem, config)
    draws = {"dt": _floats(dt, (), config.dt_min, config.dt_max),
             "controls": _disc(c_r, c_a, problem.max_acceleration, (m, n))}
    if learned[0]:
        draws["mix"] = _floats(coins[0], ())
    if learned[1]:
        draws["pick"] = _floats(coins[-1], ())
    return x_rand, t_rand, is_goal, draws
