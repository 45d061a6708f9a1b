"""Head checkpoints -> pure SteerFn/DistanceFn, and clear errors for bad checkpoints."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ldh_jax.core.errors import InputError
from ldh_jax.learned.checkpoints import load_default_heads, load_distance, load_head, load_steer, pretrained_dir, save_head
from ldh_jax.learned.models import ModelConfig, apply_params, init_params
from ldh_jax.learned.observation import Observation, ObservationConfig


def obs_batch(lead=(3, 4), k=6, seed=0):
    rng = np.random.default_rng(seed)
    f = lambda *s: jnp.asarray(rng.normal(size=(*lead, *s)), jnp.float32)  # noqa: E731
    m = lambda: jnp.asarray(rng.random((*lead, k)) < 0.5)  # noqa: E731
    return Observation(f(4), f(k, 4), m(), f(k, 4), m(), f(2))


@pytest.fixture
def steer_dir(tmp_path):
    cfg = ModelConfig(kind="steer")
    params = init_params(cfg, 3)
    path = save_head(tmp_path / "steer", params, cfg, ObservationConfig(), {"note": "test"})
    return path, cfg, params


def test_round_trip_gives_a_pure_jittable_function(steer_dir):
    path, cfg, params = steer_dir
    steer = load_steer(path, ObservationConfig())
    obs = obs_batch()
    want = apply_params(cfg, params, obs)
    np.testing.assert_allclose(steer(obs), want, atol=1e-6)
    # Usable inside someone else's jit and vmap (the planner's use).
    outer = jax.jit(jax.vmap(lambda o: jnp.sum(steer(o) ** 2)))
    np.testing.assert_allclose(outer(obs), jnp.sum(want**2, axis=(-2, -1)), rtol=1e-5)
    head = load_head(path)
    assert head.info["note"] == "test" and head.model_cfg == cfg


def test_distance_head_loads_as_distance_fn(tmp_path):
    cfg = ModelConfig(kind="distance", distance_scale=2.0)
    path = save_head(tmp_path / "d", init_params(cfg, 0), cfg, ObservationConfig())
    d = load_distance(path)(obs_batch())
    assert d.shape == (3, 4) and float(jnp.min(d)) >= 0
    with pytest.raises(InputError, match="kind"):
        load_steer(path)


def test_missing_and_empty_checkpoints(tmp_path):
    with pytest.raises(InputError, match="no such checkpoint"):
        load_head(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no checkpoint steps"):
        load_head(tmp_path / "empty")


def test_corrupt_checkpoint(steer_dir):
    path = steer_dir[0]
    hits = 0
    for root, _, files in os.walk(os.path.join(path, "0", "params")):
        for f in files:
            with open(os.path.join(root, f), "wb") as fh:
                fh.write(b"\x00garbage")
            hits += 1
    assert hits
    with pytest.raises(InputError, match="corrupt"):
        load_head(path)


def test_corrupt_metadata(steer_dir):
    path = steer_dir[0]
    meta_dir = os.path.join(path, "0", "meta")
    for f in os.listdir(meta_dir):
        with open(os.path.join(meta_dir, f), "w") as fh:
            fh.write("{not json")
    with pytest.raises(InputError, match="meta"):
        load_head(path)


def test_observation_config_mismatch(steer_dir):
    path = steer_dir[0]
    with pytest.raises(InputError, match="obs_config"):
        load_steer(path, ObservationConfig(max_neighbors=4))
    with pytest.raises(InputError, match="obs_config"):
        load_steer(path, ObservationConfig(r_sense=2.0))
    steer = load_steer(path)
    with pytest.raises(ValueError, match="max_neighbors=6"):
        steer(obs_batch(k=4))


def test_model_config_that_does_not_fit_its_observations(tmp_path):
    cfg = ModelConfig(max_neighbors=4)
    path = save_head(tmp_path / "bad", init_params(cfg, 0), cfg, ObservationConfig())
    with pytest.raises(InputError, match="do not match"):
        load_head(path)


@pytest.mark.skipif(not os.path.isdir(pretrained_dir("steer")), reason="no shipped heads in this checkout")
def test_shipped_heads_load():
    steer, distance = load_default_heads(ObservationConfig())
    obs = obs_batch()
    assert steer(obs).shape == (3, 4, 2)
    assert float(jnp.max(jnp.linalg.norm(steer(obs), axis=-1))) <= 0.5
    assert distance(obs).shape == (3, 4)


def test_repeated_calls_do_not_recompile(steer_dir):
    from ldh_jax.learned import checkpoints as heads

    steer = load_steer(steer_dir[0])
    steer(obs_batch(seed=1))
    before = heads._apply_jit._cache_size()
    for seed in range(2, 5):
        steer(obs_batch(seed=seed))
    assert heads._apply_jit._cache_size() == before


def test_loaded_head_is_a_split_head(steer_dir):
    from ldh_jax.learned.checkpoints import HeadFn
    from ldh_jax.learned.types import SplitHead

    path, cfg, params = steer_dir
    head = load_head(path)
    obs = obs_batch(seed=5)
    fn = head.fn
    assert isinstance(fn, HeadFn) and isinstance(fn, SplitHead) and fn.encoding_width == 2 * cfg.latent
    np.testing.assert_array_equal(head(obs), fn(obs))
    np.testing.assert_allclose(fn.psi(fn.encode(obs), obs.goal, obs.velocity), fn(obs), rtol=1e-6, atol=1e-7)
    leaves = jax.tree.leaves(fn)  # the parameters are the leaves: traced, not baked into a kernel
    assert len(leaves) == len(jax.tree.leaves(params))


def test_the_best_step_is_the_lowest_validation_loss_after_a_reopen(tmp_path):
    # Orbax keeps the latest and the best step; the metrics that name the best must be on disk,
    # or a reopened manager (an export, a resume, load_head) falls back to the latest step.
    import orbax.checkpoint as ocp

    from ldh_jax.learned.checkpoints import PARAMS, best_step, make_manager

    d = str(tmp_path / "ckpt")
    mngr = make_manager(d, train=False)
    for step, loss in [(1, 3.0), (2, 1.0), (3, 2.0)]:
        mngr.save(step, args=ocp.args.Composite(**{PARAMS: ocp.args.StandardSave({"w": np.ones(2)}),
                                                   "meta": ocp.args.JsonSave({})}), metrics={"val_loss": loss})
    mngr.wait_until_finished()
    assert sorted(mngr.all_steps()) == [2, 3]
    mngr.close()
    assert best_step(make_manager(d, train=False, read_only=True)) == 2
