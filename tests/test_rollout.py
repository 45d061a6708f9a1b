"""Closed-loop rollouts: analytic policies on tiny maps, failure modes, and the rollout CLI."""

from __future__ import annotations


import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ldh_jax.generate import generate_maps
from ldh_jax.learned.checkpoints import save_head
from ldh_jax.learned.models import ModelConfig, init_params
from ldh_jax.learned.observation import ObservationConfig
from ldh_jax.instances.problem import Instance, load_instance, save_instance, stack_problems, to_problem
from ldh_jax.instances.results import RESULT_FIELDS, read_results
from ldh_jax.learned.policy import (REASONS, RolloutConfig, RolloutResult, cost_to_go, make_rollout_fn, rollout, rollout_batch,
                             safe_control)
from ldh_jax.instances.solution import load_solution
from ldh_jax.exact.validator import validate
from train import rollout as rollout_cli


def open_map(starts, goals, name="open"):
    n = len(starts)
    return Instance(
        workspace_min=np.zeros(2), workspace_max=np.full(2, 8.0), box_lo=np.zeros((0, 2)), box_hi=np.zeros((0, 2)),
        starts=np.asarray(starts, float), goals=np.asarray(goals, float), robot_types=("double_integrator",) * n,
        radius=np.full(n, 0.125), max_velocity=np.full(n, 0.5), max_acceleration=np.full(n, 0.5), name=name,
    )


def pd_policy(obs):
    """Critically damped PD toward the goal part of the observation: [..., 4] -> [..., 2]."""
    return 0.25 * obs.goal[..., :2] + 1.0 * obs.goal[..., 2:]


def test_pd_policy_reaches_the_goal_on_an_open_map():
    inst = open_map([[1.5, 1.5, 0, 0], [6.5, 1.5, 0, 0]], [[3.5, 4.5, 0, 0], [6.5, 5.5, 0, 0]])
    cfg = RolloutConfig(dt=0.5, max_steps=80)
    res = jax.jit(lambda p: rollout(pd_policy, p, cfg))(to_problem(inst))
    assert bool(res.success) and int(res.reason) == RolloutResult.SUCCESS
    k = int(res.num_steps)
    assert 0 < k < 80
    final = np.asarray(res.states[k])
    assert np.all(np.sum((final - inst.goals) ** 2, axis=1) <= inst.goal_radius + 1e-6)
    # Frozen after the end, zero controls there.
    np.testing.assert_array_equal(res.states[-1], res.states[k])
    assert float(jnp.abs(res.controls[k:]).max()) == 0.0
    sol = rollout_cli.to_solution(jax.device_get(res), cfg, {})
    report = validate(inst, sol)
    assert report.valid and report.success_flag, report.errors


def test_head_on_robots_collide_and_stop_before_the_crash():
    inst = open_map([[2.0, 4.0, 0, 0], [6.0, 4.0, 0, 0]], [[6.0, 4.0, 0, 0], [2.0, 4.0, 0, 0]])
    res = rollout(pd_policy, to_problem(inst), RolloutConfig(max_steps=60))
    assert not bool(res.success) and REASONS[int(res.reason)] == "collision"
    sol = rollout_cli.to_solution(jax.device_get(res), RolloutConfig(), {})
    assert not sol.success
    report = validate(inst, sol)  # the partial trajectory up to the crash is itself valid
    assert report.valid, report.errors


def test_zero_policy_times_out():
    inst = open_map([[1.5, 1.5, 0, 0]], [[5.5, 5.5, 0, 0]])
    res = rollout(lambda o: jnp.zeros(o.goal.shape[:-1] + (2,)), to_problem(inst), RolloutConfig(max_steps=5))
    assert REASONS[int(res.reason)] == "timeout" and int(res.num_steps) == 5


def test_batched_and_chunked_rollouts_match_single_rollouts():
    maps = generate_maps(2, 0.1, 3, seed=5) + [open_map([[1.5, 1.5, 0, 0], [6.5, 1.5, 0, 0]],
                                                        [[3.5, 4.5, 0, 0], [6.5, 5.5, 0, 0]])]
    cfg = RolloutConfig(dt=0.5, max_steps=70)
    problems = stack_problems(maps, 8)
    batch = rollout_batch(pd_policy, problems, cfg)
    chunked = make_rollout_fn(pd_policy, cfg, chunk=20)(problems)  # chunks 20, 20, 20, 10; early exit
    assert bool(chunked.success[-1])
    for b, inst in enumerate(maps):
        one = rollout(pd_policy, to_problem(inst, 8), cfg)
        for res in (batch, chunked):
            np.testing.assert_allclose(res.states[b], one.states, atol=1e-6)
            np.testing.assert_allclose(res.controls[b], one.controls, atol=1e-6)
            assert int(res.reason[b]) == int(one.reason) and int(res.num_steps[b]) == int(one.num_steps)


def test_safe_control_respects_both_bounds():
    rng = np.random.default_rng(0)
    inst = open_map([[1.0 + i, 1.0, 0, 0] for i in range(6)], [[1.0 + i, 5.0, 0, 0] for i in range(6)])
    p = to_problem(inst)
    v = rng.normal(size=(6, 2))
    v = 0.5 * v / np.linalg.norm(v, axis=1, keepdims=True) * rng.random((6, 1))
    x = jnp.asarray(np.concatenate([inst.starts[:, :2], v], 1), jnp.float32)
    u = safe_control(x, jnp.asarray(rng.normal(size=(6, 2)) * 3, jnp.float32), 0.5, p)
    assert float(jnp.max(jnp.linalg.norm(u, axis=1))) <= 0.5 * (1 + 1e-5)
    assert float(jnp.max(jnp.linalg.norm(x[:, 2:] + 0.5 * u, axis=1))) <= 0.5 * (1 + 1e-5)


def test_cost_to_go_by_hand():
    u = jnp.asarray([[[1.0, 0.0]], [[0.0, 2.0]], [[0.0, 0.0]]])  # [T=3, N=1, 2]
    np.testing.assert_allclose(cost_to_go(u, jnp.asarray(2), 0.5)[:, 0], [2.5, 2.0, 0.0])


def test_rollout_cli_writes_valid_files(tmp_path):
    paths = []
    for inst in generate_maps(2, 0.1, 2, seed=1) + generate_maps(3, 0.0, 1, seed=1):
        path = tmp_path / "maps" / f"{inst.name}.yaml"
        save_instance(inst, path)
        paths.append(str(path))
    cfg = ModelConfig(kind="steer")
    head = save_head(tmp_path / "head", init_params(cfg, 0), cfg, ObservationConfig())
    out = tmp_path / "out"
    assert rollout_cli.main([*paths, "--out", str(out), "--steer", head, "--max-steps", "20"]) == 0
    rows = read_results(out / "results.csv")
    assert len(rows) == 3 and list(rows[0])[: len(RESULT_FIELDS)] == list(RESULT_FIELDS)
    for row, path in zip(rows, paths):
        sol = load_solution(out / row["solution"])
        assert sol.goal_mode == "per_robot"
        assert sol.success == (row["success"] == "1")
        assert row["reason"] in ("", "collision", "timeout")
        report = validate(load_instance(path), sol)
        assert report.valid, report.errors


def test_rollout_cli_bad_input(tmp_path, capsys):
    assert rollout_cli.main([str(tmp_path / "missing.yaml"), "--out", str(tmp_path), "--steer", str(tmp_path)]) == 2
    assert "error:" in capsys.readouterr().err


def test_rollout_cli_defaults_to_the_shipped_head(tmp_path):
    inst = generate_maps(4, 0.1, 1, seed=2)[0]
    save_instance(inst, tmp_path / "m.yaml")
    assert rollout_cli.main([str(tmp_path / "m.yaml"), "--out", str(tmp_path / "out"), "--max-steps", "50"]) == 0
    row = read_results(tmp_path / "out" / "results.csv")[0]
    sol = load_solution(tmp_path / "out" / row["solution"])
    assert validate(inst, sol).valid
    from ldh_jax.learned.checkpoints import load_head, pretrained_dir
    from ldh_jax.learned.safety import SafetyConfig

    # The head that ran is the shipped one: the file names it, and its trajectory is the shipped head's.
    shipped = load_head(pretrained_dir("steer"), "steer")
    assert os.path.realpath(sol.meta["steer"]) == os.path.realpath(shipped.path)
    ref = rollout(shipped.fn, to_problem(inst), RolloutConfig(max_steps=50, safety=SafetyConfig()))
    got = np.stack([np.asarray(t.states) for t in sol.robots], axis=1)  # [K + 1, N, 4]
    np.testing.assert_allclose(got, np.asarray(ref.states)[:len(got)], atol=1e-5)


@pytest.mark.parametrize("safety", ["on", "off"])
def test_rollout_cli_safety_matches_the_closed_loop_table(tmp_path, safety):
    """``train.rollout --safety on|off`` rolls out as ``experiments.closed_loop`` does on the same maps."""
    from experiments.closed_loop import policy_fn, run_cell
    from ldh_jax.learned.checkpoints import load_head, pretrained_dir

    insts = generate_maps(4, 0.1, 3, seed=5)
    paths = []
    for inst in insts:
        path = tmp_path / "maps" / f"{inst.name}.yaml"
        save_instance(inst, path)
        paths.append(str(path))
    out = tmp_path / safety
    assert rollout_cli.main([*paths, "--out", str(out), "--safety", safety]) == 0
    rows = read_results(out / "results.csv")
    cfg = RolloutConfig(obs=load_head(pretrained_dir("steer"), "steer").obs_cfg)
    cell = run_cell(policy_fn("learned", None), 4, 0.1, 3, safety == "on", cfg, seed=5)
    assert cell["success"] == sum(r["success"] == "1" for r in rows)
    assert cell["collision"] == sum(r["reason"] == "collision" for r in rows)
    assert cell["timeout"] == sum(r["reason"] == "timeout" for r in rows)
    for row, path in zip(rows, paths):
        sol = load_solution(out / row["solution"])
        assert sol.meta["safety"] == (safety == "on")
        assert validate(load_instance(path), sol).valid
