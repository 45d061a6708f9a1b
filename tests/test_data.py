"""``python -m train.data``: shards readable by load_shards, resume, --shard, bad input."""

import json
import os

import numpy as np

from train import data
from train.shards import list_shards, load_extras, load_shards

TINY = ["--robots", "2", "--density", "0.1", "--maps", "2", "--maps-per-shard", "1", "--no-progress"]


def test_data_cli_writes_shards_and_resumes(tmp_path, capsys):
    out = str(tmp_path / "ds")
    assert data.main(TINY + ["--workers", "0", "--out", out]) == 0
    obs, target, cfg = load_shards(os.path.join(out, "shards"))
    assert len(list_shards(out)) == 2 and len(target) > 0
    assert obs.neighbors.shape == (len(target), cfg.max_neighbors, 4)
    assert np.all(np.linalg.norm(target, axis=1) <= 0.5 + 1e-5)
    assert np.all(obs.neighbor_mask.sum(axis=1) <= 1)  # two robots: at most one neighbour
    with open(os.path.join(out, "manifest.json")) as fh:
        manifest = json.load(fh)
    st = manifest["stats"]["n2_d10"]
    assert st["maps"] == 2 and st["points"] == len(target) and st["kept"] == 2
    assert "points/s" in capsys.readouterr().out

    mtimes = {p: os.path.getmtime(p) for p in list_shards(out)}
    assert data.main(TINY + ["--workers", "1", "--out", out]) == 0  # nothing pending: no pool
    with open(os.path.join(out, "manifest.json")) as fh:
        again = json.load(fh)
    assert again["shards_skipped_this_run"] == 2 and again["shards_written_this_run"] == 0
    assert {p: os.path.getmtime(p) for p in list_shards(out)} == mtimes
    assert again["stats"]["n2_d10"]["points"] == len(target)


def test_data_worker_process_and_shard_split(tmp_path):
    out = str(tmp_path / "ds")
    assert data.main(TINY + ["--workers", "1", "--shard", "1/2", "--out", out]) == 0
    names = [os.path.basename(p) for p in list_shards(out)]
    assert names == ["n2_d10_000001-000002.npz"]  # the second shard only
    assert os.path.exists(os.path.join(out, "manifest.shard1of2.json"))
    load_shards(os.path.join(out, "shards"))


def test_data_bad_input_exit_2(tmp_path, capsys):
    out = str(tmp_path / "ds")
    for bad in (["--shard", "2/2"], ["--shard", "x"], ["--density", "1.5"], ["--robots", "0"], ["--maps", "0"]):
        assert data.main(TINY + bad + ["--out", out]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("error:")
    assert data.main(TINY + ["--workers", "0", "--maps", "1", "--out", out]) == 0
    assert data.main(TINY + ["--workers", "0", "--seed", "1", "--out", out]) == 2  # other settings, same folder
    assert "seed=0, not 1" in capsys.readouterr().err  # the refusal names the setting


def test_free_placement_data_come_from_the_free_maps_and_keep_their_folder(tmp_path, capsys):
    from ldh_jax.generate import generate_maps

    out = str(tmp_path / "ds")
    assert data.main(TINY + ["--workers", "0", "--maps", "1", "--placement", "free", "--out", out]) == 0
    with open(os.path.join(out, "settings.json")) as fh:
        assert json.load(fh)["placement"] == "free"
    obs, target, _ = load_shards(os.path.join(out, "shards"))
    inst = generate_maps(2, 0.1, 1, 0, placement="free")[0]
    assert inst.meta["placement"] == "free"
    # Each robot's first sample (time 0, not a noisy copy) sees the free map's own goal offset.
    ex = load_extras(os.path.join(out, "shards"), ("time", "robot", "noisy"))
    first = (ex["time"] == 0) & (ex["noisy"] == 0)
    offsets = np.asarray(inst.goals)[:, :2] - np.asarray(inst.starts)[:, :2]
    assert sorted(ex["robot"][first]) == [0, 1]
    for k in np.flatnonzero(first):
        want = offsets[ex["robot"][k]]
        want = want * min(1.0, 3.0 / np.linalg.norm(want))  # clipped to r_sense
        np.testing.assert_allclose(obs.goal[k, :2], want, atol=1e-4)
    assert data.main(TINY + ["--workers", "0", "--maps", "1", "--out", out]) == 2  # cells into a free folder
    assert "placement" in capsys.readouterr().err
    # A folder made before placements existed (no such setting) holds cell-centre maps and resumes as such.
    old = str(tmp_path / "old")
    assert data.main(TINY + ["--workers", "0", "--maps", "1", "--out", old]) == 0
    path = os.path.join(old, "settings.json")
    with open(path) as fh:
        settings = json.load(fh)
    del settings["placement"]
    with open(path, "w") as fh:
        json.dump(settings, fh)
    assert data.main(TINY + ["--workers", "0", "--maps", "1", "--out", old]) == 0
    assert data.main(TINY + ["--workers", "0", "--maps", "1", "--placement", "free", "--out", old]) == 2


def test_more_maps_extend_the_dataset_and_replace_a_partial_shard(tmp_path):
    out = str(tmp_path / "ds")
    args = ["--robots", "2", "--density", "0.1", "--maps-per-shard", "2", "--workers", "0", "--no-progress", "--out", out]
    assert data.main(args + ["--maps", "1"]) == 0
    assert [os.path.basename(p) for p in list_shards(out)] == ["n2_d10_000000-000001.npz"]
    assert data.main(args + ["--maps", "3"]) == 0
    assert [os.path.basename(p) for p in list_shards(out)] == ["n2_d10_000000-000002.npz", "n2_d10_000002-000003.npz"]
    with open(os.path.join(out, "manifest.json")) as fh:
        assert json.load(fh)["stats"]["n2_d10"]["maps"] == 3


def _expert_samples(cfg):
    from ldh_jax.generate import generate_maps

    inst = generate_maps(3, 0.1, 1, seed=5)[0]
    return inst, data.sample_map((inst, cfg))


def test_samples_stop_at_each_robots_own_arrival_and_label_the_held_action():
    cfg = data.DataConfig(sample_period=0.1, noise_copies=0)
    inst, smp = _expert_samples(cfg)
    assert smp["status"] == "kept"
    from ldh_jax.expert import solve_expert

    res = solve_expert(inst, cfg.expert)
    arrivals = np.asarray(res.arrivals)
    assert len(set(arrivals.tolist())) > 1  # the robots end at their own times, not the last one's
    keep = smp["keep"]
    np.testing.assert_array_equal(keep.sum(axis=0), arrivals)  # one sample per 0.1 s node until arrival
    # Parked robots stay on their goals after arriving (to the QP's tolerance: a residual
    # velocity of a few µm/s is left, which the validator accepts).
    for i, r in enumerate(res.solution.robots):
        np.testing.assert_allclose(r.states[arrivals[i]:], np.repeat(inst.goals[i:i + 1], len(r.states) - arrivals[i], 0),
                                   atol=1e-3)
        assert np.all(r.actions[arrivals[i]:] == 0.0)
    # With a 0.1 s hold the label is the node's own action.
    acts = np.stack([r.actions for r in res.solution.robots], axis=1)
    np.testing.assert_allclose(smp["actions"], acts[: len(smp["actions"])], atol=1e-5)


def test_noisy_copies_carry_tracking_labels_and_clear_the_boxes():
    cfg = data.DataConfig(sample_period=0.5, noise_copies=1, noise_position=0.05, noise_velocity=0.05)
    inst, smp = _expert_samples(cfg)
    noisy = smp["noisy"]
    s = int((~noisy).sum())
    clean_x, clean_u = smp["states"][:s], smp["actions"][:s]
    n = inst.num_robots
    assert noisy.sum() == s * n  # one copy per robot and sample
    for i in range(n):
        x = smp["states"][s * (1 + i): s * (2 + i)]
        u = smp["actions"][s * (1 + i): s * (2 + i)]
        k = smp["keep"][s * (1 + i): s * (2 + i)]
        assert not k[:, np.arange(n) != i].any()  # only the perturbed robot is labelled
        others = np.arange(n) != i
        np.testing.assert_allclose(x[:, others], clean_x[:, others])
        want = clean_u[:, i] + cfg.track_kp * (clean_x[:, i, :2] - x[:, i, :2]) + cfg.track_kd * (clean_x[:, i, 2:] - x[:, i, 2:])
        norm = np.linalg.norm(want, axis=1, keepdims=True)
        want = want * np.minimum(1.0, 0.5 / np.maximum(norm, 1e-12))
        np.testing.assert_allclose(u[k[:, i], i], want[k[:, i]], atol=1e-5)
        p = x[k[:, i], i, :2]
        if inst.num_obstacles:
            cp = np.clip(p[:, None], inst.box_lo[None], inst.box_hi[None])
            assert np.all(np.linalg.norm(cp - p[:, None], axis=-1) > 0.125)


def test_random_robot_data_keeps_each_robots_parameters(tmp_path):
    """``--random-robots``: every robot its own radius and bounds, the expert plans them, and the shards keep the
    observed parameters (own and neighbours') for heads that read them."""
    from train.shards import load_shards

    out = str(tmp_path / "ds")
    assert data.main(TINY + ["--workers", "0", "--random-robots", "--out", out]) == 0
    obs, target, _ = load_shards(out)
    assert obs.robot is not None and obs.neighbor_robot is not None and len(obs.robot) == len(target) > 0
    radius, vmax, amax = obs.robot[:, 0], obs.robot[:, 1], obs.robot[:, 2]
    assert 0.1 <= radius.min() and radius.max() <= 0.2 and len(np.unique(radius)) > 1
    assert 0.5 <= vmax.min() and vmax.max() <= 1.0 and 0.5 <= amax.min() and amax.max() <= 2.0
    assert np.all(np.linalg.norm(target, axis=-1) <= amax + 1e-4)  # each label within its own robot's a_max


def test_guided_data_observes_waypoints_as_the_goal_part(tmp_path):
    """``--guidance on``: the same samples, each goal part the robot's waypoint (about a metre ahead on its own
    shortest path) instead of its goal, as guided policy steps observe it; the labels are the expert's still."""
    from train.shards import load_shards

    plain, guided = str(tmp_path / "plain"), str(tmp_path / "guided")
    assert data.main(TINY + ["--workers", "0", "--out", plain]) == 0
    assert data.main(TINY + ["--workers", "0", "--guidance", "on", "--out", guided]) == 0
    (a, ta, _), (b, tb, _) = load_shards(plain), load_shards(guided)
    np.testing.assert_array_equal(ta, tb)  # the same expert labels
    np.testing.assert_array_equal(a.neighbors, b.neighbors)  # the same states
    dist_a, dist_b = np.linalg.norm(a.goal[:, :2], axis=-1), np.linalg.norm(b.goal[:, :2], axis=-1)
    far = dist_a > 1.5
    assert far.any() and np.all(dist_b[far] < 1.5)  # a waypoint within the lookahead, not the far goal
    assert not np.array_equal(a.goal, b.goal)
