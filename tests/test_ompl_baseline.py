"""OMPL peer baselines (experiments/baselines/ompl.py).

The checker and path tests need no OMPL. The planning tests need the ``baselines`` extra and
are skipped without it. They look ompl up without importing it: the 1.7.0 bindings crash at
interpreter exit, which would fail the whole pytest run, so only the spawned workers import
them (``pytest.importorskip`` would import them here).
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import sys

import jax
import numpy as np
import pytest

from experiments.baselines import ompl as baseline
from ldh_jax.exact import geometry, reference
from ldh_jax.instances.problem import instance_from_dict
from ldh_jax.instances.results import read_results
from ldh_jax.exact.validator import validate_files

# db-CBS's swap2_double_integrator.yaml (2 robots swap across an empty 5 x 5 m room), inlined
# so that the test runs without the shared benchmark folder.
SWAP2_YAML = """\
environment: {min: [0, 0], max: [5, 5], obstacles: []}
robots:
  - {type: double_integrator_0, start: [1, 2.5, 0, 0], goal: [4, 2.5, 0, 0]}
  - {type: double_integrator_0, start: [4, 2.5, 0, 0], goal: [1, 2.5, 0, 0]}
"""
# OMPL's runs are deterministic for a seed (each stops at its first solution). With seed 3
# both planners solve swap2 in under a second here; some seeds need more than 20 s.
SEED = 3


def _ompl_version() -> str | None:
    if importlib.util.find_spec("ompl") is None:
        return None
    return importlib.metadata.version("ompl")


needs_ompl = pytest.mark.skipif(_ompl_version() != baseline.OMPL_VERSION,
                                reason=f"needs the baselines extra (ompl=={baseline.OMPL_VERSION})")


def test_numpy_geometry_matches_ldh_jax_geometry():
    rng = np.random.default_rng(0)
    k = 512
    p0, p1 = rng.uniform(0, 4, (k, 2)), rng.uniform(0, 4, (k, 2))
    p1[:64, 0] = p0[:64, 0]  # axis-parallel and zero-length segments take other branches
    p1[64:96] = p0[64:96]
    lo = rng.uniform(1, 2.5, (k, 2))
    hi = lo + rng.uniform(0.05, 1.0, (k, 2))
    # The checker's geometry is the float64 reference validator's.
    assert baseline.segment_box_distance is reference.segment_box_distance
    assert baseline.closest_approach is reference.closest_approach
    ours = baseline.segment_box_distance(p0, p1, lo, hi)
    ref = jax.vmap(geometry.segment_box_distance)(p0, p1, lo, hi)
    np.testing.assert_allclose(ours, np.asarray(ref), atol=1e-5)

    q0, q1 = rng.uniform(0, 4, (k, 2)), rng.uniform(0, 4, (k, 2))
    ours = baseline.closest_approach(p0, p1, q0, q1)
    ref = jax.vmap(geometry.segment_pair_distance)(p0, p1, q0, q1)
    np.testing.assert_allclose(ours, np.asarray(ref), atol=1e-5)


def _one_box_instance(start):
    return instance_from_dict({
        "environment": {"min": [-2, -2], "max": [3, 3], "obstacles": [{"type": "box", "center": [0.5, 0.5], "size": [1, 1]}]},
        "robots": [{"type": "double_integrator", "start": start, "goal": [2.5, 2.5, 0, 0]},
                   {"type": "double_integrator", "start": [2.5, -1.5, 0, 0], "goal": [-1.5, 2.5, 0, 0]}],
    })


def test_checker_tests_the_outgoing_segment_exactly():
    # Robot 0 (r = 0.125) cuts the box's corner (1, 1): both ends of its 1 s step are 0.13 m
    # from the box, but the middle of the step passes 0.057 m from the corner.
    x = np.array([[1.13, 0.95, -0.18, 0.18], [2.5, -1.5, 0.0, 0.0]])
    inst = _one_box_instance(x[0].tolist())
    assert not baseline.Checker.for_instance(inst, step=1.0)(x)
    # The same state with a step too short to reach the corner is valid.
    assert baseline.Checker.for_instance(inst, step=0.01)(x)
    # Two robots that pass through each other within one step, clear at both ends.
    pair = np.array([[2.0, -1.5, 0.45, 0.0], [2.45, -1.5, -0.45, 0.0]])
    assert not baseline.Checker.for_instance(inst, step=1.0)(pair)
    # Over the speed bound (0.5 m/s), or a disc through the workspace wall.
    assert not baseline.Checker.for_instance(inst)(np.array([[2.0, 2.0, 0.4, 0.4], [2.5, -1.5, 0, 0]]))
    assert not baseline.Checker.for_instance(inst)(np.array([[2.9, 2.0, 0.0, 0.0], [2.5, -1.5, 0, 0]]))


def test_expand_path_clips_controls_and_follows_euler():
    start = np.array([[0.0, 0.0, 0.1, 0.0]])
    controls = np.array([[[3.0, 4.0]], [[0.0, -0.5]]])  # [C=2, N=1, 2]; the first exceeds a_max = 2
    states, actions, durations = baseline.expand_path(start, controls, np.array([2, 1]), np.array([2.0]), step=0.1)
    np.testing.assert_allclose(actions[:, 0], [[1.2, 1.6], [1.2, 1.6], [0.0, -0.5]])
    np.testing.assert_allclose(durations, [0.1, 0.1, 0.1])
    # v: 0.1,0 -> 0.22,0.16 -> 0.34,0.32 -> 0.34,0.27; p advances with the old velocity.
    np.testing.assert_allclose(states[:, 0], [[0, 0, 0.1, 0], [0.01, 0, 0.22, 0.16], [0.032, 0.016, 0.34, 0.32],
                                              [0.066, 0.048, 0.34, 0.27]], atol=1e-12)


def test_missing_extra_gives_one_line_hint(monkeypatch, capsys, tmp_path):
    def not_installed(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", not_installed)
    assert baseline.main(["swap2.yaml", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err == "error: OMPL baselines need the extra: pip install -e .[baselines]\n"

    monkeypatch.setattr(importlib.metadata, "version", lambda name: "2.0.1")
    assert baseline.main(["swap2.yaml", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "ompl==1.7.0" in err and "pip install -e .[baselines]" in err

    monkeypatch.setitem(sys.modules, "ompl", None)  # what `import ompl` does without the package
    with pytest.raises(baseline.MissingExtra, match=r"pip install -e \.\[baselines\]"):
        baseline._load_bindings()


@needs_ompl
def test_plans_swap2_with_rrt_and_sst(tmp_path):
    maps = tmp_path / "maps"
    maps.mkdir()
    (maps / "swap2.yaml").write_text(SWAP2_YAML)
    rows = baseline.run_baseline([str(maps / "swap2.yaml")], "rrt", time_limit=30, out_dir=str(tmp_path / "rrt"),
                                 workers=1, seed=SEED)
    assert baseline.main([str(maps / "swap2.yaml"), "--planner", "sst", "--time-limit", "30",
                          "--out", str(tmp_path / "sst"), "--workers", "1", "--seed", str(SEED)]) == 0
    rows += read_results(tmp_path / "sst" / "results.csv")
    for row, planner in zip(rows, ("rrt", "sst")):
        assert row["variant"] == baseline.PLANNERS[planner] and row["planner"] == "ompl"
        assert int(row["success"]) == 1, row
        assert int(row["nodes"]) > 1 and float(row["propagations_per_s"]) > 0
        report = validate_files(str(maps / "swap2.yaml"), str(tmp_path / planner / row["solution"]))
        assert report.valid and report.success_flag, report.summary()
        assert report.cost == pytest.approx(float(row["cost"]), rel=1e-4)
