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


PAPER = (0.125, 0.5, 0.5)  # the paper's robot: radius, v_max, a_max


def _obs(velocity, obstacles=(), neighbors=(), robot=PAPER, others=None):
    """One robot's observation with the given boxes [(c - p, h)] and neighbours [x^j - x^i]; ``robot`` its own
    (radius, v_max, a_max), ``others`` each neighbour's (default: the same robot)."""
    def pad(rows, width=4):
        a = np.zeros((K, width), np.float32)
        m = np.zeros(K, bool)
        for k, r in enumerate(rows):
            a[k], m[k] = r, True
        return jnp.asarray(a), jnp.asarray(m)

    o, om = pad(obstacles)
    n, nm = pad(neighbors)
    params, _ = pad(others if others is not None else [robot] * len(neighbors), 3)
    return Observation(jnp.zeros(4), n, nm, o, om, jnp.asarray(velocity, jnp.float32), jnp.asarray(robot, jnp.float32),
                       params)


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


def test_each_robot_keeps_its_own_clearance_and_takes_its_share_of_the_braking():
    # Head-on at 0.3 m/s each, 0.9 m apart: for two paper robots there is room to spare, for a 0.4 m
    # neighbour (r_i + r_j = 0.525 m) the pair must brake now.
    head_on = [[0.9, 0.0, -0.6, 0.0]]
    u = jnp.asarray([0.2, 0.0])
    small = safe_action(_obs([0.3, 0.0], neighbors=head_on), u)
    big = safe_action(_obs([0.3, 0.0], neighbors=head_on, others=[(0.4, 0.5, 0.5)]), u)
    np.testing.assert_allclose(small, u, atol=1e-6)
    assert float(big[0]) < 0.0
    # A neighbour that brakes three times as hard (a_max 1.5) leaves this robot a quarter of the change.
    close = [[0.6, 0.0, -0.6, 0.0]]
    even = safe_action(_obs([0.3, 0.0], neighbors=close), u)
    strong = safe_action(_obs([0.3, 0.0], neighbors=close, others=[(0.125, 0.5, 1.5)]), u)
    assert float(strong[0]) > float(even[0])  # it brakes less: the other robot takes more of it
    # Its own a_max bounds the result: a db-CBS robot (2 m/s^2) is clipped at 2, not at the paper's 0.5.
    fast = safe_action(_obs([0.0, 0.0], robot=(0.15, 0.5, 2.0)), jnp.asarray([3.0, 0.0]))
    np.testing.assert_allclose(jnp.linalg.norm(fast), 2.0, atol=1e-5)


def test_a_wall_is_a_line_seen_from_after_the_step():
    # Sliding along a wall 0.16 m away (zero-size element at the closest point): the gap after the step is
    # the same 0.16 m, not the larger distance to that point; moving toward the wall shrinks it.
    wall = [[0.0, -0.16, 0.0, 0.0]]
    normals, bounds = constraints(_obs([0.5, 0.0], [wall[0]]), SafetyConfig())
    along = float(bounds[K])
    _, toward = constraints(_obs([0.5, -0.2], [wall[0]]), SafetyConfig())
    assert float(toward[K]) < along
    # By hand: gap 0.16 - 0.125 - 0.03 = 0.005 m, A = 0.25, dt = 0.1: S = -A dt + sqrt((A dt)^2 + 2 A gap),
    # nothing closing, so the bound is S / dt (a point at the wall's closest point would allow about 2 m/s^2).
    speed = -0.025 + np.sqrt(0.025**2 + 2 * 0.25 * 0.005)
    np.testing.assert_allclose(along, speed / 0.1, rtol=1e-4)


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
