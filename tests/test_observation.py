import jax
import jax.numpy as jnp
import numpy as np

from ldh_jax.learned.observation import ObservationConfig, observe
from ldh_jax.instances.problem import Instance, stack_problems, to_problem


def _inst(starts, boxes=()):
    n = len(starts)
    lo = np.array([b[0] for b in boxes], float).reshape(-1, 2)
    hi = np.array([b[1] for b in boxes], float).reshape(-1, 2)
    s = np.asarray(starts, float)
    return Instance(np.zeros(2), np.full(2, 8.0), lo, hi, s, s, ("double_integrator",) * n,
                    np.full(n, 0.125), np.full(n, 0.5), np.full(n, 0.5))


def test_goal_neighbors_obstacles():
    inst = _inst([[4.0, 4.0, 0.1, 0.0], [5.0, 4.0, 0.0, 0.2], [4.0, 6.5, 0.0, 0.0], [7.9, 7.9, 0, 0]],
                 [((2.0, 3.5), (3.0, 4.5)), ((4.5, 0.0), (5.5, 1.0))])
    prob = to_problem(inst)
    goal = jnp.asarray(inst.starts).at[0].set(jnp.array([0.0, 4.0, 0.0, 0.0]))
    cfg = ObservationConfig(r_sense=3.0, max_neighbors=3, max_obstacles=4, include_walls=False)
    o = jax.tree.map(lambda a: a[0], observe(jnp.asarray(inst.starts), goal, prob, cfg))
    np.testing.assert_allclose(o.goal, [-3.0, 0.0, -0.1, 0.0], atol=1e-6)  # 4 m clipped to r_sense
    np.testing.assert_array_equal(o.neighbor_mask, [True, True, False])  # robot 3 is 5.5 m away
    np.testing.assert_allclose(o.neighbors[0], [1.0, 0.0, -0.1, 0.2], atol=1e-6)  # nearest first
    np.testing.assert_allclose(o.neighbors[1], [0.0, 2.5, -0.1, 0.0], atol=1e-6)
    np.testing.assert_allclose(o.neighbors[2], 0.0)
    # Box 0's closest point is (3, 4): 1 m away. Box 1's is (4.5, 1.0): sqrt(0.25 + 9) > 3.
    np.testing.assert_array_equal(o.obstacle_mask, [True, False, False, False])
    # Box 0 as (centre - p, half-size): centre (2.5, 4), half-size (0.5, 0.5).
    np.testing.assert_allclose(o.obstacles[0], [-1.5, 0.0, 0.5, 0.5], atol=1e-6)
    np.testing.assert_allclose(o.velocity, [0.1, 0.0], atol=1e-6)  # own velocity


def test_box_features_describe_any_box():
    # A long wall-like box: nearest by its closest point, described by centre and half-size.
    inst = _inst([[4.0, 4.0, 0.0, 0.0]], [((0.5, 5.0), (7.5, 5.2))])
    cfg = ObservationConfig(max_obstacles=2, include_walls=False)
    o = jax.tree.map(lambda a: a[0], observe(jnp.asarray(inst.starts), jnp.asarray(inst.goals), to_problem(inst), cfg))
    np.testing.assert_array_equal(o.obstacle_mask, [True, False])
    np.testing.assert_allclose(o.obstacles[0], [0.0, 1.1, 3.5, 0.1], atol=1e-6)
    # The closest point is recovered from the features: clip(0, c - h, c + h) = (0, 1.0).
    c, h = o.obstacles[0, :2], o.obstacles[0, 2:]
    np.testing.assert_allclose(np.clip(0.0, c - h, c + h), [0.0, 1.0], atol=1e-6)


def test_walls_and_batching():
    inst = _inst([[0.5, 4.0, 0, 0], [4.0, 4.0, 0, 0]])
    cfg = ObservationConfig(max_obstacles=2)
    batch = stack_problems([inst, inst])
    obs = jax.jit(jax.vmap(lambda p: observe(p.start, p.goal, p, cfg)))(batch)
    assert obs.obstacles.shape == (2, 2, 2, 4) and obs.neighbors.shape == (2, 2, 6, 4)
    np.testing.assert_allclose(obs.obstacles[0, 0, 0], [-0.5, 0.0, 0.0, 0.0], atol=1e-6)  # left wall: size 0
    assert not bool(obs.obstacle_mask[0, 1].any())  # robot at the centre sees no wall within 3 m
