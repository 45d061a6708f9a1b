"""Training loop on tiny synthetic shards: smoke test, exact resume, bad input, distance."""

from __future__ import annotations

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ldh_jax.core.errors import InputError
from ldh_jax.generate import generate_maps
from ldh_jax.learned.checkpoints import save_head
from ldh_jax.learned.models import ModelConfig, init_params
from ldh_jax.learned.observation import ObservationConfig, observe
from ldh_jax.instances.problem import stack_problems, to_problem
from train import distance as distance_cli
from train import steer as steer_cli
from train.shards import write_shard
from train.trainer import TrainConfig, load_dataset, train


def pd_label(obs):
    u = 0.25 * obs.goal[..., :2] + 1.0 * obs.goal[..., 2:]
    n = jnp.linalg.norm(u, axis=-1, keepdims=True)
    return u * jnp.minimum(1.0, 0.45 / jnp.maximum(n, 1e-9))


def write_synthetic_shards(directory, maps=4, per_map=40, seed=0, cfg=ObservationConfig()):
    """Real observations of random states on generated maps, labelled by a PD rule."""
    rng = np.random.default_rng(seed)
    for k, inst in enumerate(generate_maps(3, 0.1, maps, seed)):
        p = to_problem(inst)
        pos = rng.uniform(0.5, 7.5, (per_map, 3, 2))
        vel = rng.uniform(-0.3, 0.3, (per_map, 3, 2))
        xs = jnp.asarray(np.concatenate([pos, vel], -1), jnp.float32)
        obs = jax.vmap(lambda x: observe(x, p.goal, p, cfg))(xs)
        obs = jax.tree.map(lambda a: np.asarray(a).reshape(-1, *a.shape[2:]), obs)
        write_shard(os.path.join(directory, f"shard_{k:03d}.npz"), obs, np.asarray(pd_label(obs)), cfg)


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    d = tmp_path_factory.mktemp("shards")
    write_synthetic_shards(str(d))
    return str(d)


TINY = TrainConfig(batch_size=64, epochs=4, plateau_patience=1)


def test_one_epoch_smoke_through_the_cli(shards, tmp_path):
    w = tmp_path / "w"
    assert steer_cli.main(["--data", shards, "--out", str(w), "--epochs", "1", "--eval-maps", "0"]) == 0
    rows = [json.loads(line) for line in open(w / "metrics.jsonl")]
    assert len(rows) == 1 and np.isfinite(rows[0]["val_loss"])
    assert (w / "loss.png").stat().st_size > 0
    summary = json.load(open(w / "summary.json"))
    assert summary["points"] == 4 * 40 * 3 and summary["best_epoch"] == 1


def test_a_head_with_robot_features_trains_and_records_the_robots_it_saw(shards, tmp_path):
    """Shards of today's observe() carry the robots' parameters: a head trained with --robot-features reads them,
    and every head records the ranges it was trained on (the planner warns outside them)."""
    from ldh_jax.learned.checkpoints import load_head, outside_training
    from ldh_jax.generate import generate_maps

    data = load_dataset(shards)
    assert data.obs.robot is not None and data.obs.robot.shape[-1] == 3
    w = tmp_path / "w"
    assert steer_cli.main(["--data", shards, "--out", str(w), "--epochs", "1", "--eval-maps", "0",
                           "--robot-features"]) == 0
    head = load_head(str(w), "steer")
    assert head.model_cfg.robot_features
    assert head.model_cfg.robot_ranges == ((0.125, 0.125), (0.5, 0.5), (0.5, 0.5))  # the data's paper robots
    db_cbs = generate_maps(2, 0.1, 1, 0, robot_type="double_integrator_0", obstacles="boxes")
    lines = outside_training(db_cbs, {"steer": head.fn})
    assert [line.split(" has ")[1].split()[0] for line in lines] == ["radius", "max_acceleration"]


def test_interrupted_training_resumes_to_the_same_parameters(shards, tmp_path):
    data = load_dataset(shards)
    cfg = ModelConfig()
    full = train(data, cfg, TINY, str(tmp_path / "full"), progress=False)
    part = train(data, cfg, TINY, str(tmp_path / "resumed"), stop_after=2, progress=False)
    assert len(part.history) == 2
    resumed = train(data, cfg, TINY, str(tmp_path / "resumed"), progress=False)
    assert [h["epoch"] for h in resumed.history] == [1, 2, 3, 4]
    assert [h["val_loss"] for h in resumed.history] == [h["val_loss"] for h in full.history]
    for a, b in zip(jax.tree.leaves(full.params), jax.tree.leaves(resumed.params)):
        np.testing.assert_array_equal(a, b)
    assert full.history[-1]["val_loss"] < full.history[0]["val_loss"]
    lines = open(tmp_path / "resumed" / "metrics.jsonl").read().splitlines()
    assert len(lines) == 4
    # A finished run called again trains nothing more and returns the same best params.
    again = train(data, cfg, TINY, str(tmp_path / "resumed"), progress=False)
    assert again.best_epoch == full.best_epoch


def test_same_seed_same_result_other_seed_differs(shards, tmp_path):
    data = load_dataset(shards)
    one = dict(batch_size=64, epochs=1)
    a = train(data, ModelConfig(), TrainConfig(**one), str(tmp_path / "a"), progress=False)
    b = train(data, ModelConfig(), TrainConfig(**one), str(tmp_path / "b"), progress=False)
    c = train(data, ModelConfig(), TrainConfig(seed=1, **one), str(tmp_path / "c"), progress=False)
    assert a.history[0]["val_loss"] == b.history[0]["val_loss"] != c.history[0]["val_loss"]


def test_workdir_from_another_config_is_refused(shards, tmp_path):
    data = load_dataset(shards)
    train(data, ModelConfig(), TrainConfig(batch_size=64, epochs=1), str(tmp_path / "w"), progress=False)
    with pytest.raises(InputError, match="train_config"):
        train(data, ModelConfig(), TrainConfig(batch_size=32, epochs=1), str(tmp_path / "w"), progress=False)
    with pytest.raises(InputError, match="model_config"):
        train(data, ModelConfig(latent=8), TrainConfig(batch_size=64, epochs=1), str(tmp_path / "w"), progress=False)


def test_fine_tuning_starts_from_the_heads_parameters(shards, tmp_path):
    """--init W: the head's own sizes and parameters, so the first epoch starts where it ended."""
    data = load_dataset(shards)
    cfg = ModelConfig(latent=8)
    base = train(data, cfg, TINY, str(tmp_path / "base"), progress=False)
    w = tmp_path / "tuned"
    s = steer_cli.train_steer(shards, str(w), eval_maps=0, progress=False, init=str(tmp_path / "base"),
                              epochs=1, batch_size=64, learning_rate=1e-4)
    assert s["model"]["latent"] == 8 and s["init"] == str(tmp_path / "base")
    fresh = train(data, cfg, TrainConfig(batch_size=64, epochs=1), str(tmp_path / "fresh"), progress=False)
    assert s["best_val_loss"] < fresh.best_val_loss
    assert s["best_val_loss"] < 1.5 * base.best_val_loss
    assert steer_cli.main(["--data", shards, "--out", str(tmp_path / "x"), "--init", str(tmp_path / "base"),
                           "--hidden", "32", "--eval-maps", "0"]) == 2


def test_model_that_does_not_fit_the_data(shards, tmp_path):
    with pytest.raises(InputError, match="max_neighbors"):
        train(load_dataset(shards), ModelConfig(max_neighbors=3), TINY, str(tmp_path / "w"), progress=False)


def test_missing_and_corrupt_shards(tmp_path, capsys):
    assert steer_cli.main(["--data", str(tmp_path / "none"), "--out", str(tmp_path / "w")]) == 2
    assert "no data shards" in capsys.readouterr().err
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "x.npz").write_bytes(b"PK\x03\x04 not really a zip")
    assert steer_cli.main(["--data", str(bad), "--out", str(tmp_path / "w")]) == 2
    assert "corrupt" in capsys.readouterr().err


def pd_steer_params(cfg: ModelConfig, kp=0.25, kd=1.0):
    """Deep Sets weights that compute bound_norm(2 (kp g_pos + kd g_vel)) exactly: a PD policy."""
    params = jax.tree.map(jnp.zeros_like, init_params(cfg, 0))
    w0 = np.zeros(params["psi"]["linear0"]["kernel"].shape, np.float32)
    w1 = np.zeros(params["psi"]["linear1"]["kernel"].shape, np.float32)
    goal0 = 2 * cfg.latent  # Ψ's input is [s_obstacles; s_neighbors; goal / scale]
    gains = [kp * cfg.position_scale] * 2 + [kd * cfg.velocity_scale] * 2
    for d in range(4):  # relu(x) - relu(-x) = x through the hidden layer
        w0[goal0 + d, 2 * d], w0[goal0 + d, 2 * d + 1] = 1.0, -1.0
        w1[2 * d, d % 2], w1[2 * d + 1, d % 2] = 2 * gains[d], -2 * gains[d]
    params["psi"]["linear0"]["kernel"] = jnp.asarray(w0)
    params["psi"]["linear1"]["kernel"] = jnp.asarray(w1)
    return params


def test_distance_pipeline_end_to_end_and_resume(tmp_path):
    cfg = ModelConfig(kind="steer")
    steer_w = save_head(tmp_path / "steer", pd_steer_params(cfg), cfg, ObservationConfig())
    w = tmp_path / "dist"
    kw = dict(maps=6, heldout_maps=3, configs=((1, 0.0), (2, 0.0)), progress=False, epochs=3, batch_size=64)
    part = distance_cli.train_distance(str(steer_w), str(w), stop_after=1, **kw)
    assert part["epochs_done"] == 1 and "spearman" not in part
    s = distance_cli.train_distance(str(steer_w), str(w), **kw)
    assert s["epochs_done"] == 3 and s["points"] > 0
    assert -1.0 <= s["spearman"] <= 1.0
    assert sum(v["success"] for v in s["train_rollouts"].values()) > 0
    # Labels: cost-to-go is non-negative, and 0 at each successful trajectory's end.
    data = load_dataset(str(w / "data"))
    assert float(data.target.min()) >= 0.0 and np.any(data.target == 0.0)


def test_cost_to_go_labels_run_to_each_robots_own_arrival():
    inst = generate_maps(2, 0.0, 1, seed=0)[0]
    probs = stack_problems([inst])
    t1 = 6  # T = 6 steps; the rollout stops after 5 (num_steps), robot 0 arrives at step 3
    states = jnp.tile(probs.start[:, None], (1, t1 + 1, 1, 1))
    states = states.at[0, 3:, 0].set(probs.goal[0, 0])  # robot 1 never arrives
    controls = jnp.zeros((1, t1, 2, 2)).at[0, :5, :, 0].set(jnp.asarray([1.0, 2.0, 3.0, 4.0, 5.0])[:, None])
    obs, ctg, keep = distance_cli._label(states, controls, jnp.asarray([5]), ObservationConfig(), 0.5, 2, probs)
    # Sampled times 0, 2, 4, 6 (4 and 6 are past robot 0's arrival), then the arrivals (3 for robot 0).
    np.testing.assert_array_equal(keep[0, :, 0], [True, True, False, False, True, False])
    assert not np.any(keep[0, :, 1])
    # Σ ‖u‖² Δt from t to the arrival only: the controls after it (16, 25) do not count.
    np.testing.assert_allclose(ctg[0, [0, 1, 4], 0], [(1 + 4 + 9) * 0.5, 9 * 0.5, 0.0])
    assert obs.goal.shape == (1, 6, 2, 4)


def test_labels_of_a_robot_that_arrived_survive_a_later_crash(tmp_path):
    """A failed rollout still labels the robots that reached their goals before it stopped."""
    inst = generate_maps(2, 0.0, 1, seed=0)[0]
    probs = stack_problems([inst])
    states = jnp.tile(probs.start[:, None], (1, 5, 1, 1)).at[0, 1:, 1].set(probs.goal[0, 1])
    controls = jnp.ones((1, 4, 2, 2)) * 0.1
    _, ctg, keep = distance_cli._label(states, controls, jnp.asarray([2]), ObservationConfig(), 0.5, 2, probs)
    assert np.any(keep[0, :, 1]) and not np.any(keep[0, :, 0])
    np.testing.assert_allclose(ctg[0, 0, 1], 0.02 * 0.5, rtol=1e-6)  # one step of ‖u‖² = 0.02


def test_export_of_finished_workdirs_writes_loadable_heads_and_a_card(shards, tmp_path):
    from ldh_jax.learned.checkpoints import load_distance, load_steer
    from train import all as all_cli

    steer_w = tmp_path / "steer"
    steer_cli.train_steer(shards, str(steer_w), eval_maps=0, progress=False, epochs=1, batch_size=64)
    cfg = ModelConfig(kind="steer")
    pd = save_head(tmp_path / "pd", pd_steer_params(cfg), cfg, ObservationConfig())
    dist_w = tmp_path / "dist"
    distance_cli.train_distance(pd, str(dist_w), maps=4, heldout_maps=2, configs=((1, 0.0),), progress=False,
                                epochs=1, batch_size=64)
    dest = tmp_path / "pretrained"
    assert all_cli.main(["--out", str(tmp_path / "x"), "--export", str(dest),
                         "--export-only", str(steer_w), str(dist_w)]) == 0
    card = (dest / "CARD.md").read_text()
    assert "Spearman" in card and "480 expert" in card
    obs = load_dataset(shards).obs
    assert load_steer(dest / "steer")(obs).shape == (480, 2)
    assert load_distance(dest / "distance")(obs).shape == (480,)
    # Only parameters and metadata are shipped, not the optimizer state.
    assert not any(p.name == "train" for p in (dest / "steer").rglob("*"))


def test_train_all_runs_the_stages_with_a_dagger_round(tmp_path, capsys):
    """expert data -> steer -> DAgger round -> steer on both -> rollouts -> distance.

    A one-epoch head on three maps never reaches a goal, so the distance stage must stop
    with a clear error (the distance stage itself is tested above with a PD head).
    """
    from train import all as all_cli

    out = tmp_path / "all"
    argv = ["--out", str(out), "--robots", "2", "--density", "0.0", "--maps", "3", "--workers", "0",
            "--epochs", "1", "--eval-maps", "2", "--distance-maps", "3", "--heldout-maps", "2",
            "--dagger-rounds", "1", "--dagger-maps", "2"]
    assert all_cli.main(argv) == 2
    assert "no robot reached its goal" in capsys.readouterr().err
    first = json.load(open(out / "steer" / "summary.json"))
    steer = json.load(open(out / "steer1" / "summary.json"))
    assert steer["data"] == [str(out / "data"), str(out / "dagger1" / "shards")]
    assert steer["points"] > first["points"]  # the relabels were added
    assert "closed_loop" in steer and (out / "rollouts" / "results.csv").exists()
    assert all_cli._sources(steer) == "`data`, `dagger1`"


def test_validation_is_split_by_map_and_weights_count():
    from train.trainer import split

    group = np.repeat(np.arange(20), 7)
    tr, va = split(len(group), TrainConfig(val_fraction=0.2), group)
    assert set(group[tr]).isdisjoint(set(group[va]))
    assert len(set(group[va])) == 4 and len(tr) + len(va) == len(group)
    # Without map ids the split is by point.
    tr, va = split(140, TrainConfig(val_fraction=0.2))
    assert len(va) == 28


def test_loss_weights_scale_each_points_share():
    from train.trainer import _loss

    cfg = ModelConfig(kind="steer")
    obs = load_shards_for_test()  # 3 robots' observations
    params = init_params(cfg, 0)
    target = jnp.zeros((3, 2))
    w = jnp.asarray([1.0, 0.0, 0.0])
    single = _loss(cfg, params, jax.tree.map(lambda a: a[:1], obs), target[:1])
    np.testing.assert_allclose(_loss(cfg, params, obs, target, w), single, rtol=1e-5)


def load_shards_for_test():
    inst = generate_maps(3, 0.1, 1, 0)[0]
    p = to_problem(inst)
    return observe(jnp.asarray(inst.starts, jnp.float32), p.goal, p, ObservationConfig())
