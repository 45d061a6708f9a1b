"""The planner's draws are jax.random's numbers, bit for bit (:mod:`ldh_jax.planner.sampling`).

The planner hashes its counters with a threefry of its own (it compiles several times faster
than jax.random's loop on XLA:CPU). Every committed tree and result depends on those numbers
being jax.random's: these tests hold them to it, under the vmaps the planner puts them in,
so a JAX upgrade that changed jax.random's algorithm shows up here first.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ldh_jax.planner import sampling

import sampling_oracle

KEYS = jax.random.split(jax.random.key(7), 6).reshape(2, 3)  # batch axes, as look_ahead's vmaps give them


def _twice(fn):
    return jax.jit(jax.vmap(jax.vmap(fn)))


def _bits(a) -> np.ndarray:
    a = np.asarray(a)
    return a.view(np.uint32) if a.dtype == np.float32 else a


@pytest.mark.parametrize("shape", [(), (1,), (5,), (4, 2), (3, 16)])
def test_uniform_is_jax_randoms_bit_for_bit(shape):
    lo, hi = jnp.array([-1.0, 0.5]), jnp.array([2.0, 8.0])  # per-column bounds (the workspace's)
    bounds = (lo, hi) if shape and shape[-1] == 2 else (-1.5, 3.0)
    mine = _twice(lambda k: sampling.uniform(k, shape, *bounds))(KEYS)
    ref = _twice(lambda k: jax.random.uniform(k, shape, jnp.float32, *bounds))(KEYS)
    assert mine.shape == ref.shape == KEYS.shape + shape
    np.testing.assert_array_equal(_bits(mine), _bits(ref))


@pytest.mark.parametrize("num", [2, 4, 5])
def test_split_is_jax_randoms_bit_for_bit(num):
    mine = _twice(lambda k: jax.random.key_data(sampling.split(k, num)))(KEYS)
    ref = _twice(lambda k: jax.random.key_data(jax.random.split(k, num)))(KEYS)
    np.testing.assert_array_equal(np.asarray(mine), np.asarray(ref))


def test_fold_in_is_jax_randoms_bit_for_bit_for_every_iteration_count():
    its = jnp.array([0, 1, 2, 63, 64, 4095, 123_456, 2**31 - 1], jnp.int32)
    key = jax.random.key(3)
    mine = jax.jit(jax.vmap(lambda i: jax.random.key_data(sampling.fold_in(key, i))))(its)
    ref = jax.jit(jax.vmap(lambda i: jax.random.key_data(jax.random.fold_in(key, i))))(its)
    np.testing.assert_array_equal(np.asarray(mine), np.asarray(ref))
    # the iteration keys, the planner's composition of both
    mine = jax.jit(jax.vmap(lambda i: jax.random.key_data(sampling_oracle.iteration_keys(key, i))))(its)
    ref = jax.jit(jax.vmap(lambda i: jax.random.key_data(jax.random.split(jax.random.fold_in(key, i), 5))))(its)
    np.testing.assert_array_equal(np.asarray(mine), np.asarray(ref))


def test_uniform_lies_in_its_bounds_and_spreads():
    u = np.asarray(jax.jit(lambda k: sampling.uniform(k, (4096,), 2.0, 3.0))(jax.random.key(0)))
    assert u.min() >= 2.0 and u.max() < 3.0
    assert abs(u.mean() - 2.5) < 0.02 and len(np.unique(u)) > 4000


@pytest.mark.parametrize("learned", [(False, False), (True, True), (False, True)])
def test_an_iterations_draws_in_five_chains_are_those_drawn_one_by_one(learned):
    """iteration_draws (one hash chain per depth of the key tree, what the planner runs) against
    sample_target and step_draws of iteration_keys (one chain per draw), under look_ahead's vmaps."""
    from ldh_jax.instances.problem import stack_problems
    from ldh_jax.planner import PlannerConfig, planning_problem
    from planner_cases import make_instance

    inst = make_instance([[1, 1, 0, 0], [3, 3, 0, 0], [2, 0.5, 0, 0]], [[3, 1, 0, 0], [1, 3, 0, 0], [0.5, 2, 0, 0]])
    problem = jax.tree.map(lambda a: a[0], planning_problem(stack_problems([inst])))
    config = PlannerConfig(num_controls=7, goal_bias=0.4)
    its = jnp.array([0, 1, 2, 63, 64, 4095, 123_456, 2**31 - 1], jnp.int32)

    def fused(k, i):
        return sampling.iteration_draws(k, i, problem, config, learned)

    def one_by_one(k, i):
        ks = sampling_oracle.iteration_keys(k, i)
        return (*sampling.sample_target(ks[0], problem, config), sampling_oracle.step_draws(ks, problem, config, learned))

    def vm(f):  # the maps' batch axes, and look_ahead's axis of iterations under one key
        return _twice(lambda k: jax.vmap(f, in_axes=(None, 0))(k, its))

    mine, ref = vm(fused)(KEYS), vm(one_by_one)(KEYS)
    assert jax.tree.structure(mine) == jax.tree.structure(ref)
    coins = {"mix"} if learned[0] else set()
    assert set(mine[3]) == {"dt", "controls"} | coins | ({"pick"} if learned[1] else set())
    assert mine[0].shape == (2, 3, 8, 3, 4) and mine[3]["controls"].shape == (2, 3, 8, 7, 3, 2)
    for a, b in zip(jax.tree.leaves(mine), jax.tree.leaves(ref)):
        np.testing.assert_array_equal(_bits(a), _bits(b))
    assert mine[2].any() and not mine[2].all()  # both branches of the goal coin are in the comparison
