import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from ldh_jax.exact.moving import from_trajectories, moving_clearance
from ldh_jax.exact.reference import euler_step
from ldh_jax.instances.solution import RobotTrajectory

clearance = jax.jit(moving_clearance)


def _traj(rng, k=5):
    dts = rng.uniform(0.1, 0.75, k)
    x = [np.array([*rng.uniform(1, 7, 2), 0.0, 0.0])]
    acts = rng.uniform(-0.35, 0.35, (k, 2))
    for a, dt in zip(acts, dts):
        p = x[-1]
        x.append(euler_step(p, a, dt))
    return RobotTrajectory(np.stack(x), acts, dts)


def _position(traj, t):
    times = np.concatenate([[0.0], np.cumsum(traj.durations)])
    if t >= times[-1]:
        return traj.states[-1, :2]
    k = np.searchsorted(times, t, side="right") - 1
    return traj.states[k, :2] + traj.states[k, 2:] * (t - times[k])


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000))
def test_moving_clearance_matches_dense_sampling(seed):
    rng = np.random.default_rng(seed)
    others = [_traj(rng), _traj(rng, 3)]
    obs = from_trajectories(others, [0.125, 0.125], max_nodes=8)
    p0, v = rng.uniform(1, 7, 2), rng.uniform(-0.5, 0.5, 2)
    t0, dt = rng.uniform(0, 4.0), rng.uniform(0.1, 0.75)
    exact = float(clearance(*(jnp.asarray(a, jnp.float32) for a in (p0, v, t0, dt, 0.125)), obs))
    ts = np.linspace(t0, t0 + dt, 3001)
    dense = min(np.linalg.norm(p0 + v * (t - t0) - _position(o, t)) for o in others for t in ts) - 0.25
    assert exact <= dense + 1e-4
    assert dense - exact <= 2e-3  # sampling resolution (relative speed <= ~1 m/s over dt / 3000)


def test_parked_obstacle_and_padding():
    parked = RobotTrajectory(np.array([[2.0, 2.0, 0, 0], [2.0, 2.0, 0, 0]]), np.zeros((1, 2)), np.array([1.0]))
    obs = from_trajectories([parked], [0.125], max_nodes=4)
    # Long after the obstacle's plan ended it still sits at (2, 2).
    gap = clearance(jnp.array([1.0, 2.0]), jnp.array([0.5, 0.0]), 50.0, 0.5, 0.125, obs)
    np.testing.assert_allclose(float(gap), 0.75 - 0.25, atol=1e-5)
    empty = from_trajectories([], [])
    assert np.isinf(float(clearance(jnp.zeros(2), jnp.zeros(2), 0.0, 0.5, 0.125, empty)))
