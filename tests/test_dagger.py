"""DAgger: expert relabels of the states a steer policy visits, resumable, trainable with the expert data."""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from ldh_jax.expert import ExpertConfig, solve_expert
from ldh_jax.generate import generate_maps
from ldh_jax.learned.checkpoints import save_head
from ldh_jax.learned.models import ModelConfig
from ldh_jax.learned.observation import ObservationConfig
from tests.test_training import pd_steer_params, write_synthetic_shards
from train import dagger
from train import steer as steer_cli
from train.shards import list_shards, read_shard
from train.trainer import load_dataset


def test_start_steps_pick_uniform_steps_and_some_shortly_before_the_end():
    cfg = dagger.DaggerConfig(uniform_states=3, end_states=2)
    steps = np.array([0, 3, 100, 400])
    ks = dagger.start_steps(steps, 0.1, cfg, np.random.default_rng(0))
    assert ks.shape == (4, 5)
    assert np.all(ks >= 0) and np.all(ks <= steps[:, None])
    late = steps[2:, None] - ks[2:, 3:]
    assert np.all((late >= 5) & (late <= 40))


def test_expert_starts_from_a_moving_state():
    """A DAgger start moves at full speed: the expert must brake from it, not reject it."""
    inst = generate_maps(2, 0.0, 1, seed=3)[0]
    starts = inst.starts.copy()
    starts[:, 2:] = [[0.5, 0.0], [0.0, -0.5]]
    res = solve_expert(dataclasses.replace(inst, starts=starts), ExpertConfig())
    assert res.kept, res.reason
    np.testing.assert_allclose(res.solution.robots[0].states[0, 2:], [0.5, 0.0])


def test_dagger_cli_writes_relabelled_shards_resumes_and_trains(tmp_path, capsys):
    cfg = ModelConfig(kind="steer")
    head = save_head(tmp_path / "steer", pd_steer_params(cfg), cfg, ObservationConfig())
    out = tmp_path / "dagger"
    argv = ["--steer", str(head), "--out", str(out), "--robots", "2", "--density", "0.1", "--maps", "3",
            "--uniform-states", "1", "--end-states", "1", "--workers", "0", "--no-progress"]
    assert dagger.main(argv) == 0
    shards = list_shards(str(out / "shards"))
    assert len(shards) == 1
    obs, target, _ = read_shard(shards[0])
    assert len(target) > 0 and np.all(np.linalg.norm(target, axis=1) <= 0.5 + 1e-6)
    stats = json.load(open(out / "manifest.json"))["stats"]["total"]
    assert stats["maps"] == 6  # two policy states per rollout map
    # Only the visited states are labelled: at most one point per robot and start, all at t = 0.
    assert len(target) <= stats["kept"] * 2
    with np.load(shards[0]) as z:
        assert np.all(z["time"] == 0.0) and not z["noisy"].any()
    before = open(shards[0], "rb").read()
    assert dagger.main(argv) == 0  # a rerun skips the finished shard
    assert open(shards[0], "rb").read() == before
    assert "skipped" not in capsys.readouterr().err
    # The rollout maps' placement is part of the folder's settings: free maps go to a folder of their own.
    assert json.load(open(out / "settings.json"))["data"]["placement"] == "cells"
    assert dagger.main(argv + ["--placement", "free"]) == 2
    assert "placement" in capsys.readouterr().err
    free = tmp_path / "dagger_free"
    assert dagger.main([a if a != str(out) else str(free) for a in argv] + ["--placement", "free"]) == 0
    assert json.load(open(free / "settings.json"))["data"]["placement"] == "free"
    with np.load(list_shards(str(free / "shards"))[0]) as z:
        assert not np.array_equal(z["time"], np.zeros(0))  # labels written
    # Another head on the same folder is refused, naming the settings file.
    other = save_head(tmp_path / "steer2", pd_steer_params(cfg, kp=0.5), cfg, ObservationConfig())
    assert dagger.main(argv[:1] + [str(other)] + argv[2:]) == 2
    assert "settings.json" in capsys.readouterr().err
    # The steer trainer reads the expert data and the relabels together.
    data = tmp_path / "expert"
    write_synthetic_shards(str(data))
    both = load_dataset([str(data), str(out / "shards")])
    assert both.size == load_dataset(str(data)).size + len(target)
    assert steer_cli.main(["--data", str(data), str(out), "--out", str(tmp_path / "w"), "--epochs", "1",
                           "--eval-maps", "0"]) == 0


def test_only_failed_takes_states_from_the_failed_rollouts_alone():
    from jax.tree_util import Partial

    from ldh_jax.planner.heuristics import pd_steer
    from ldh_jax.learned.policy import RolloutConfig

    maps = generate_maps(2, 0.0, 3, seed=5)
    rcfg = RolloutConfig(max_steps=300)
    zero = Partial(lambda obs: 0.0 * obs.goal[..., :2])  # never moves: every rollout times out
    cfg = dagger.DaggerConfig(uniform_states=0, end_states=2, only_failed=True)
    stalled, counts = dagger.policy_instances(zero, maps, cfg, rcfg, seed=0)
    assert counts["timeout"] == 3 and len(stalled) == 3 * 2
    # The stalled states are the starts themselves (the robots never moved).
    assert all(np.allclose(s.starts, m.starts) for s, m in zip(stalled, [m for m in maps for _ in range(2)]))
    pd = Partial(pd_steer, kp=0.25, kd=1.0)
    moved, counts = dagger.policy_instances(pd, maps, cfg, rcfg, seed=0)
    assert counts["success"] >= 1 and len(moved) == 2 * (3 - counts["success"])
    every, _ = dagger.policy_instances(pd, maps, dataclasses.replace(cfg, only_failed=False), rcfg, seed=0)
    assert len(every) == 3 * 2
