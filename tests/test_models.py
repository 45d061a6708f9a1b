"""Deep Sets heads: masking and permutation invariance, output bounds, shapes, configs."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ldh_jax.learned.models import ModelConfig, apply_params, bound_norm, config_for, init_params
from ldh_jax.learned.observation import Observation, ObservationConfig

K = 6


def random_obs(rng, lead=(5,), k=K):
    f = lambda *s: jnp.asarray(rng.normal(size=(*lead, *s)), jnp.float32)  # noqa: E731
    return Observation(
        goal=f(4), neighbors=f(k, 4), neighbor_mask=jnp.asarray(rng.random((*lead, k)) < 0.5),
        obstacles=f(k, 4), obstacle_mask=jnp.asarray(rng.random((*lead, k)) < 0.5), velocity=f(2),
    )


@pytest.fixture(params=["steer", "distance"])
def head(request):
    cfg = ModelConfig(kind=request.param)
    params = init_params(cfg, 0)
    return cfg, params, jax.jit(lambda p, o: apply_params(cfg, p, o))


def test_padded_elements_do_not_change_outputs(head):
    cfg, params, f = head
    rng = np.random.default_rng(0)
    obs = random_obs(rng)
    junk = random_obs(rng)
    # Overwrite every masked-out row with unrelated values.
    changed = obs.replace(
        neighbors=jnp.where(obs.neighbor_mask[..., None], obs.neighbors, 100 * junk.neighbors),
        obstacles=jnp.where(obs.obstacle_mask[..., None], obs.obstacles, 100 * junk.obstacles),
    )
    np.testing.assert_allclose(f(params, obs), f(params, changed), rtol=1e-6, atol=1e-6)


def test_set_order_does_not_change_outputs(head):
    cfg, params, f = head
    rng = np.random.default_rng(1)
    obs = random_obs(rng)
    pn, po = rng.permutation(K), rng.permutation(K)
    perm = obs.replace(neighbors=obs.neighbors[:, pn], neighbor_mask=obs.neighbor_mask[:, pn],
                       obstacles=obs.obstacles[:, po], obstacle_mask=obs.obstacle_mask[:, po])
    np.testing.assert_allclose(f(params, obs), f(params, perm), rtol=1e-5, atol=1e-6)


def test_outputs_change_with_real_elements(head):
    cfg, params, f = head
    obs = random_obs(np.random.default_rng(2))
    moved = obs.replace(neighbors=obs.neighbors + 1.0, neighbor_mask=jnp.ones_like(obs.neighbor_mask))
    assert not np.allclose(f(params, obs), f(params, moved))


def test_steer_is_bounded_and_distance_nonnegative():
    rng = np.random.default_rng(3)
    obs = random_obs(rng, lead=(64,))
    big = obs.replace(goal=obs.goal * 1e3, neighbors=obs.neighbors * 1e3)
    for seed in range(3):
        s = ModelConfig(kind="steer", max_acceleration=0.5)
        u = apply_params(s, init_params(s, seed), big)
        assert u.shape == (64, 2)
        assert float(jnp.max(jnp.linalg.norm(u, axis=-1))) <= 0.5 + 1e-6
        d = ModelConfig(kind="distance")
        c = apply_params(d, init_params(d, seed), big)
        assert c.shape == (64,) and float(jnp.min(c)) >= 0.0


def test_bound_norm_keeps_direction_and_is_smooth_at_zero():
    z = jnp.asarray([[3.0, 4.0], [0.0, 0.0], [1e-8, 0.0]])
    u = bound_norm(z, 0.5)
    np.testing.assert_allclose(u[0] / jnp.linalg.norm(u[0]), [0.6, 0.8], rtol=1e-6)
    np.testing.assert_allclose(u[1], [0.0, 0.0])
    g = jax.grad(lambda v: jnp.sum(bound_norm(v, 0.5)))(jnp.zeros(2))
    assert np.all(np.isfinite(g))


def test_any_leading_axes():
    cfg = ModelConfig()
    params = init_params(cfg, 0)
    obs = random_obs(np.random.default_rng(4), lead=(2, 3, 4))
    assert apply_params(cfg, params, obs).shape == (2, 3, 4, 2)
    flat = jax.tree.map(lambda a: a.reshape(24, *a.shape[3:]), obs)
    np.testing.assert_allclose(apply_params(cfg, params, obs).reshape(24, 2), apply_params(cfg, params, flat), atol=1e-6)


def test_default_sizes_follow_the_paper():
    p = init_params(ModelConfig(), 0)
    assert p["phi_obstacle"]["linear0"]["kernel"].shape == (4, 64)
    assert p["phi_obstacle"]["linear1"]["kernel"].shape == (64, 16)
    assert p["rho_neighbor"]["linear0"]["kernel"].shape == (16, 64)
    assert p["psi"]["linear0"]["kernel"].shape == (38, 64)  # 2 x 16 + goal 4 + own velocity 2
    assert p["psi"]["linear1"]["kernel"].shape == (64, 2)


def test_configs():
    with pytest.raises(ValueError, match="kind"):
        ModelConfig(kind="value")
    cfg = config_for("distance", ObservationConfig(max_neighbors=3, max_obstacles=5))
    assert (cfg.max_neighbors, cfg.max_obstacles, cfg.out_dim) == (3, 5, 1)
    with pytest.raises(ValueError, match="max_neighbors"):
        ModelConfig().check_observation_config(ObservationConfig(max_neighbors=3))
    assert ModelConfig.from_dict({"kind": "steer", "phi_hidden": [32, 32]}).phi_hidden == (32, 32)


def test_encoder_then_psi_equals_the_full_head(head):
    # The planner caches encode(obs) per tree node and runs only Ψ per use: the split must
    # give the full head's numbers (it is the same ops; the tolerance is for fusion).
    from ldh_jax.learned.models import encode_params, head_params

    cfg, params, f = head
    obs = random_obs(np.random.default_rng(4), lead=(7, 3))
    enc = jax.jit(lambda p, o: encode_params(cfg, p, o))(params, obs)
    assert enc.shape == (7, 3, cfg.encoding_width)
    split = jax.jit(lambda p, e, g, v: head_params(cfg, p, e, g, v))(params, enc, obs.goal, obs.velocity)
    np.testing.assert_allclose(split, f(params, obs), rtol=1e-6, atol=1e-7)
    # The encoding reads only the sets: another goal and velocity leave it as it is.
    other = obs.replace(goal=obs.goal + 1.0, velocity=-obs.velocity)
    np.testing.assert_array_equal(encode_params(cfg, params, other), encode_params(cfg, params, obs))


def test_a_head_exported_with_modes_1_still_loads_and_other_modes_are_refused():
    # Heads exported before the multi-mode option was removed carry "modes": 1.
    cfg = ModelConfig()
    d = {**dataclasses.asdict(cfg), "modes": 1}
    assert ModelConfig.from_dict(d) == cfg
    with pytest.raises(ValueError, match="multi-mode"):
        ModelConfig.from_dict({**d, "modes": 3})


def _with_robots(obs, rng, lead=(5,), k=K):
    own = jnp.asarray(np.stack([rng.uniform(0.1, 0.2, lead), rng.uniform(0.5, 1.0, lead), rng.uniform(0.5, 2.0, lead)],
                               -1), jnp.float32)
    others = jnp.asarray(np.stack([rng.uniform(0.1, 0.2, (*lead, k)), rng.uniform(0.5, 1.0, (*lead, k)),
                                   rng.uniform(0.5, 2.0, (*lead, k))], -1), jnp.float32)
    return obs.replace(robot=own, neighbor_robot=others)


@pytest.mark.parametrize("kind", ["steer", "distance"])
def test_a_head_with_robot_features_reads_each_robots_parameters(kind):
    """With robot_features the head sees its own and each neighbour's radius and bounds: its steer output is
    bounded by its own a_max, a neighbour's size changes the output, and the split (encode, then Ψ) is the head."""
    from ldh_jax.learned.models import encode_params, head_params

    cfg = ModelConfig(kind=kind, robot_features=True)
    params = init_params(cfg, 1)
    rng = np.random.default_rng(3)
    obs = _with_robots(random_obs(rng), rng)
    obs = obs.replace(neighbor_mask=jnp.ones_like(obs.neighbor_mask))
    out = apply_params(cfg, params, obs)
    split = head_params(cfg, params, encode_params(cfg, params, obs), obs.goal, obs.velocity)
    np.testing.assert_allclose(out, split, rtol=1e-6, atol=1e-6)
    bigger = obs.replace(neighbor_robot=obs.neighbor_robot.at[..., 0].add(0.1))
    assert not np.allclose(apply_params(cfg, params, bigger), out)
    if kind == "steer":
        far = obs.replace(goal=obs.goal * 100)  # saturated: the norm reaches the robot's own bound
        norms = np.linalg.norm(np.asarray(apply_params(cfg, params, far)), axis=-1)
        assert np.all(norms < np.asarray(obs.robot[:, 2]) + 1e-6)  # its own a_max bounds it...
        assert norms.max() > 0.5  # ...not the paper's 0.5 m/s^2 (these robots brake up to 2 m/s^2)
    with pytest.raises(ValueError, match="robots' parameters"):
        apply_params(cfg, params, obs.replace(robot=None, neighbor_robot=None))
    # A config round trip keeps the field (checkpoints), and the older heads' meta (without it) reads as off.
    assert ModelConfig.from_dict(dataclasses.asdict(cfg)).robot_features
    meta = dataclasses.asdict(ModelConfig())
    del meta["robot_features"], meta["robot_ranges"]
    assert not ModelConfig.from_dict(meta).robot_features
