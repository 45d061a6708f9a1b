"""Hindsight targets: the relabelled goal part is the expert's own later state, exactly."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ldh_jax.generate import generate_maps
from ldh_jax.learned.observation import ObservationConfig, observe
from ldh_jax.instances.problem import to_problem
from train import hindsight
from train.shards import read_shard, write_shard

CFG = ObservationConfig()
PERIOD = 0.2


def trajectory(inst, steps: int, seed: int = 0):
    """Joint states [T, N, 4] on the 0.2 s grid: each robot under its own constant acceleration
    (not a feasible plan; the relabelling reads only the observations)."""
    rng = np.random.default_rng(seed)
    n = len(inst.starts)
    p0 = rng.uniform(0.5, 7.5, (n, 2))
    v0 = rng.uniform(-0.3, 0.3, (n, 2))
    acc = rng.uniform(-0.05, 0.05, (n, 2))
    t = PERIOD * np.arange(steps)[:, None, None]
    return np.concatenate([p0 + v0 * t + 0.5 * acc * t**2, v0 + acc * t], axis=-1).astype(np.float32)


def shard_of(inst, xs, path):
    problem = to_problem(inst)
    goals = jnp.asarray(inst.goals)
    obs = jax.vmap(lambda x: observe(x, goals, problem, CFG))(jnp.asarray(xs))  # [T, N, ...]
    steps, n = xs.shape[:2]
    flat = jax.tree.map(lambda a: np.asarray(a).reshape((steps * n,) + a.shape[2:]), obs)
    noisy = np.zeros(steps * n, bool)
    noisy[::7] = True  # DART copies are not clean demonstrations: never a pair's end
    write_shard(path, flat, np.arange(steps * n * 2, dtype=np.float32).reshape(-1, 2), CFG,
                map_index=np.zeros(steps * n, np.int64), robot=np.tile(np.arange(n), steps),
                time=np.repeat(PERIOD * np.arange(steps), n).astype(np.float32), noisy=noisy,
                weight=np.full(steps * n, 0.5, np.float32))
    return noisy


def test_copies_carry_the_later_state_as_target_and_keep_scene_and_label(tmp_path):
    inst = generate_maps(4, 0.2, 1, seed=3)[0]
    xs = trajectory(inst, 30)
    noisy = shard_of(inst, xs, str(tmp_path / "in.npz"))
    counts = hindsight.relabel_shard(str(tmp_path / "in.npz"), str(tmp_path / "out.npz"), [0.2, 0.6], 1.0, 0)
    obs_in, y_in, _ = read_shard(str(tmp_path / "in.npz"))
    obs, y, _ = read_shard(str(tmp_path / "out.npz"))
    with np.load(str(tmp_path / "out.npz")) as z:
        robot, time, tau, weight = z["robot"], z["time"], z["tau"], z["weight"]
    assert counts["kept"] == len(y) > 0 and np.all(weight == 0.5)
    n = xs.shape[1]
    far = 0
    for k in range(len(y)):
        step, i, ahead = int(round(time[k] / PERIOD)), int(robot[k]), int(round(tau[k] / PERIOD))
        src = step * n + i
        assert not noisy[src] and not noisy[(step + ahead) * n + i]
        want = xs[step + ahead, i] - xs[step, i]
        np.testing.assert_allclose(obs.goal[k], want, atol=2e-5)
        np.testing.assert_array_equal(y[k], y_in[src])  # the expert's own action at t
        np.testing.assert_array_equal(obs.obstacles[k], obs_in.obstacles[src])
        np.testing.assert_array_equal(obs.neighbors[k], obs_in.neighbors[src])
        far += np.linalg.norm(inst.goals[i, :2] - xs[step, i, :2]) > CFG.r_sense
    assert far > 0, "robots farther than r_sense from their goal are relabelled through a shared box"
    # Every clean pair is found: a pair is lost only when the goal part was clipped and no box is seen twice.
    clean_pairs = sum(1 for tau in (1, 3) for s in range(30 - tau) for i in range(n)
                      if not noisy[s * n + i] and not noisy[(s + tau) * n + i])
    assert counts["pairs"] <= clean_pairs and counts["pairs"] >= 0.8 * clean_pairs


def test_cli_resumes_and_refuses_data_without_times(tmp_path, capsys):
    inst = generate_maps(2, 0.1, 1, seed=1)[0]
    data = tmp_path / "data" / "shards"
    shard_of(inst, trajectory(inst, 12), str(data / "a.npz"))
    out = tmp_path / "hs"
    assert hindsight.main(["--data", str(tmp_path / "data"), "--out", str(out), "--no-progress"]) == 0
    first = (out / "shards" / "shards_a.npz").read_bytes()
    assert hindsight.main(["--data", str(tmp_path / "data"), "--out", str(out), "--no-progress"]) == 0
    assert "1 were done" in capsys.readouterr().out
    assert (out / "shards" / "shards_a.npz").read_bytes() == first
    bare = tmp_path / "bare"
    obs, y, cfg = read_shard(str(data / "a.npz"))
    write_shard(str(bare / "b.npz"), obs, y, cfg)
    assert hindsight.main(["--data", str(bare), "--out", str(tmp_path / "x"), "--no-progress"]) != 0
    err = capsys.readouterr().err
    assert "b.npz" in err and "map_index" in err
