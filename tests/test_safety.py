"""The safety layer: inactive when nothing is near, braking barriers, closed-loop safety."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.tree_util import Partial

from ldh_jax.learned.observation import Observation, ObservationConfig
from ldh_jax.planner.heuristics import pd_steer
from ldh_jax.instances.problem import Instance, stack_problems
from ldh_jax.learned.policy import RolloutConfig, RolloutResult, make_rollout_fn
from ldh_jax.learned.safety import SafetyConfig, constraints, safe_action, with_safety

K = 3


def _obs(velocity, obstacles=(), neighbors=()):
    """One robot's observation with the given boxes [(c - p, h)] and neighbours [x^j - x^i]."""
    def pad(rows):
        a = np.zeros((K, 4), np.float32)
        m = np.zeros(K, bool)
        for k, r in enumerate(rows):
            a[k], m[k] = r, True
        return jnp.asarray(a), jnp.asarray(m)

    o, om = pad(obstacles)
    n, nm = pad(neighbors)
    return Observation(jnp.zeros(4), n, nm, o, om, jnp.asarray(velocity, jnp.float32))


def test_nothing_near_leaves_the_action_alone():
    u = jnp.asarray([0.3, -0.2])
    np.testing.assert_allclose(safe_action(_obs([0.4, 0.0]), u), u, atol=1e-6)
    # Too fast a request is only clipped to a_max.
    np.testing.assert_allclose(jnp.linalg.norm(safe_action(_obs([0.0, 0.0]), jnp.asarray([3.0, 0.0]))), 0.5, atol=1e-6)


def test_closing_on_a_box_brakes_and_moving_away_does_not():
    cfg = SafetyConfig()
    box = [1.0, 0.0, 0.5, 0.5]  # closest point 0.5 m ahead along +x: 0.4 m/s needs braking, and can
    toward = safe_action(_obs([0.4, 0.0], [box]), jnp.asarray([0.5, 0.0]), cfg)
    normals, bounds = constraints(_obs([0.4, 0.0], [box]), cfg)
    assert float(toward[0]) < 0.0  # it must brake, not accelerate into the box
    assert float(jnp.dot(normals[K], toward)) <= float(bounds[K]) + 1e-4  # neighbours come first
    assert -0.5 < float(bounds[K]) < 0.0  # a feasible braking bound
    away = safe_action(_obs([-0.4, 0.0], [box]), jnp.asarray([-0.2, 0.1]), cfg)
    np.testing.assert_allclose(away, [-0.2, 0.1], atol=1e-6)


def test_neighbours_share_the_braking():
    # Head-on at 0.3 m/s each, 0.6 m apart: each robot brakes by the same amount.
    a = safe_action(_obs([0.3, 0.0], neighbors=[[0.6, 0.0, -0.6, 0.0]]), jnp.asarray([0.2, 0.0]))
    b = safe_action(_obs([-0.3, 0.0], neighbors=[[-0.6, 0.0, 0.6, 0.0]]), jnp.asarray([-0.2, 0.0]))
    assert float(a[0]) < 0.0
    np.testing.assert_allclose(a, -b, atol=1e-5)


def test_gradients_flow_through_the_layer():
    obs = _obs([0.4, 0.1], [[0.75, 0.0, 0.5, 0.5]], [[0.5, 0.3, -0.2, 0.0]])
    g = jax.grad(lambda u: jnp.sum(safe_action(obs, u) ** 2))(jnp.asarray([0.3, 0.2]))
    assert np.all(np.isfinite(np.asarray(g)))


def _corridor_map(n_maps: int, seed: int = 0) -> list[Instance]:
    """A robot driven straight at a box (its goal lies behind it), from random offsets."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_maps):
        y = 4.0 + rng.uniform(-0.4, 0.4)
        start = np.array([[1.0, y, rng.uniform(0.0, 0.5), 0.0]])
        goal = np.array([[7.0, 4.0, 0.0, 0.0]])
        out.append(Instance(np.zeros(2), np.full(2, 8.0), np.array([[3.5, 3.5]]), np.array([[4.5, 4.5]]), start, goal,
                            ("double_integrator",), np.full(1, 0.125), np.full(1, 0.5), np.full(1, 0.5), name=f"m{k}"))
    return out


def test_pd_into_a_box_collides_without_and_never_with_the_layer():
    maps = _corridor_map(8)
    probs = stack_problems(maps, 1)
    policy = Partial(pd_steer)
    plain = make_rollout_fn(policy, RolloutConfig(max_steps=300))(probs)
    safe = make_rollout_fn(policy, RolloutConfig(max_steps=300, safety=SafetyConfig()))(probs)
    assert int(jnp.sum(plain.reason == RolloutResult.COLLISION)) >= 4  # the control shows the danger is real
    assert int(jnp.sum(safe.reason == RolloutResult.COLLISION)) == 0


def test_with_safety_is_a_steer_fn_and_compiles_once():
    f = with_safety(Partial(pd_steer))
    obs = jax.tree.map(lambda a: jnp.stack([a, a]), _obs([0.4, 0.0], [[0.75, 0.0, 0.5, 0.5]]))
    traces = []

    @jax.jit
    def call(fn, o):
        traces.append(1)
        return fn(o)

    out = call(f, obs)
    call(with_safety(Partial(pd_steer)), obs)  # a new wrapper of the same config reuses the trace
    assert out.shape == (2, 2) and len(traces) == 1
    assert ObservationConfig().max_obstacles >= K
