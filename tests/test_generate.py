import subprocess
import sys

import numpy as np
import pytest

from ldh_jax.generate import generate_maps, largest_free_region
from ldh_jax.instances.problem import load_instance


@pytest.mark.parametrize("n,density", [(4, 0.1), (8, 0.2), (16, 0.2)])
def test_maps_follow_the_paper(n, density):
    for inst in generate_maps(n, density, 5, seed=3):
        assert inst.num_robots == n
        assert inst.num_obstacles == round(density * 64)
        np.testing.assert_allclose(inst.box_hi - inst.box_lo, 1.0)
        np.testing.assert_array_equal(inst.starts[:, 2:], 0)
        np.testing.assert_array_equal(inst.goals[:, 2:], 0)
        assert np.all(np.linalg.norm(inst.starts[:, :2] - inst.goals[:, :2], axis=1) >= 1.0)
        for pts in (inst.starts[:, :2], inst.goals[:, :2]):
            d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(n) * 10
            assert d.min() >= 1.0
        occ = np.zeros((8, 8), bool)
        for lo in inst.box_lo.astype(int):
            occ[lo[1], lo[0]] = True
        region = largest_free_region(occ)
        for p in np.concatenate([inst.starts[:, :2], inst.goals[:, :2]]):
            assert region[int(p[1]), int(p[0])]


def test_reproducible_and_prefix_stable():
    a = generate_maps(8, 0.2, 3, seed=0)
    b = generate_maps(8, 0.2, 5, seed=0)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.starts, y.starts)
        np.testing.assert_array_equal(x.box_lo, y.box_lo)
    c = generate_maps(8, 0.2, 3, seed=1)
    assert not np.array_equal(a[0].starts, c[0].starts)


def test_largest_free_region_is_4_connected():
    occ = np.array([[0, 1], [1, 0]], bool)  # diagonal free cells are not connected
    assert largest_free_region(occ).sum() == 1


def test_cli_writes_loadable_files(tmp_path):
    r = subprocess.run([sys.executable, "-m", "ldh_jax.generate", "--robots", "4", "--density", "0.2",
                        "--count", "3", "--seed", "0", "--out", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    files = sorted(tmp_path.glob("*.yaml"))
    assert len(files) == 3
    assert load_instance(files[0]).num_robots == 4
    r = subprocess.run([sys.executable, "-m", "ldh_jax.generate", "--density", "1.5", "--out", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--density" in r.stderr


@pytest.mark.parametrize("n,density", [(4, 0.1), (8, 0.2), (16, 0.2), (32, 0.1)])
def test_free_placement_keeps_its_stated_clearances_anywhere_in_the_region(n, density):
    from ldh_jax.generate import CLEARANCE, GAP, MIN_TRAVEL

    maps = generate_maps(n, density, 5, seed=3, placement="free")
    off_centre = 0
    for inst in maps:
        assert inst.meta["placement"] == "free" and "_free_" in inst.name
        r = inst.radius[0]
        occ = np.zeros((8, 8), bool)
        for lo in inst.box_lo.astype(int):
            occ[lo[1], lo[0]] = True
        region = largest_free_region(occ)
        for pts in (inst.starts[:, :2], inst.goals[:, :2]):
            d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(n) * 10
            assert d.min() >= 2 * r + GAP - 1e-9
            assert np.all(pts >= r + CLEARANCE - 1e-9) and np.all(pts <= 8 - r - CLEARANCE + 1e-9)
            for p in pts:
                gap = np.linalg.norm(np.maximum(np.maximum(inst.box_lo - p, p - inst.box_hi), 0), axis=-1)
                assert gap.min() >= r + CLEARANCE - 1e-9
                assert region[int(p[1]), int(p[0])]  # in the region every robot can reach
            off_centre += int(np.sum(np.abs(pts - np.floor(pts) - 0.5).max(axis=1) > 0.05))
        assert np.all(np.linalg.norm(inst.starts[:, :2] - inst.goals[:, :2], axis=1) >= MIN_TRAVEL)
    assert off_centre > n  # not cell centres: anywhere in the free space
    again = generate_maps(n, density, 2, seed=3, placement="free")  # reproducible, and apart from the cell maps
    np.testing.assert_array_equal(again[1].starts, maps[1].starts)
    assert generate_maps(n, density, 1, seed=3)[0].name != maps[0].name


def test_free_maps_load_back_with_their_meta_and_robots_may_share_a_cell(tmp_path):
    r = subprocess.run([sys.executable, "-m", "ldh_jax.generate", "--robots", "16", "--density", "0.2", "--count", "4",
                        "--seed", "0", "--placement", "free", "--out", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    shared = 0
    for path in sorted(tmp_path.glob("*.yaml")):
        inst = load_instance(path)  # the loader's own checks: every start and goal clear and apart
        assert inst.meta == {"generator": "ldh_jax.generate", "placement": "free", "clearance": 0.02, "gap": 0.15,
                             "density": 0.2, "seed": 0}
        cells = [tuple(c) for c in np.floor(inst.starts[:, :2]).astype(int)]
        shared += len(cells) - len(set(cells))
    assert shared > 0


def _reachable_disc_paths(inst) -> bool:
    """Every robot's start and goal lie in one component of the 5 cm grid of points its disc clears."""
    from scipy import ndimage

    size = float(inst.workspace_max[0])
    g = int(round(size / 0.05))
    c = (np.arange(g) + 0.5) * (size / g)
    pts = np.stack(np.meshgrid(c, c, indexing="ij"), -1).reshape(-1, 2)
    r = float(inst.radius.max())
    ok = np.all((pts >= r) & (pts <= size - r), axis=-1)
    for lo, hi in zip(inst.box_lo, inst.box_hi):
        ok &= np.linalg.norm(np.maximum(np.maximum(lo - pts, pts - hi), 0), axis=-1) >= r
    labels, _ = ndimage.label(ok.reshape(g, g))
    cell = lambda p: labels[min(int(p[0] / size * g), g - 1), min(int(p[1] / size * g), g - 1)]  # noqa: E731
    return all(cell(s) == cell(t) != 0 for s, t in zip(inst.starts[:, :2], inst.goals[:, :2]))


def test_64_robots_fit_the_paper_maps_on_half_cells_and_128_on_16_m_maps():
    for n, d, size in ((64, 0.1, None), (64, 0.2, None), (128, 0.1, 16), (128, 0.2, 16)):
        for placement in ("cells", "free"):
            for inst in generate_maps(n, d, 2, seed=5, placement=placement, size=size):
                load_back = inst  # the loader's own checks run in save/load below
                assert inst.num_robots == n and inst.workspace_max[0] == (size or 8)
                assert inst.num_obstacles == round(d * (size or 8) ** 2)
                if placement == "cells":
                    pitch = 0.5 if size is None else 1.0  # 64 robots need more places than 58 or 51 free cells
                    frac = np.mod(inst.starts[:, :2] / pitch, 1.0)
                    np.testing.assert_allclose(frac, 0.5, atol=1e-9)
                assert _reachable_disc_paths(load_back)
    assert generate_maps(128, 0.1, 1, seed=5, size=16)[0].name.startswith("n128_d10_w16_s5_")


def test_random_box_maps_like_db_cbs(tmp_path):
    for n, size, placement in ((2, 5.0, "cells"), (8, 5.0, "free"), (16, 10.0, "free")):
        maps = generate_maps(n, 0.1, 3, seed=9, robot_type="double_integrator_0", placement=placement,
                             obstacles="boxes", size=size)
        for inst in maps:
            sides = inst.box_hi - inst.box_lo
            assert np.all(sides >= 0.1)
            covered = np.prod(sides, axis=1).sum() / size**2
            assert 0.1 <= covered < 0.1 + np.prod(sides, axis=1).max() / size**2 + 1e-9  # filled up to the density
            for a in range(inst.num_obstacles):  # boxes do not overlap
                for b in range(a):
                    assert not (np.all(inst.box_lo[a] < inst.box_hi[b]) and np.all(inst.box_lo[b] < inst.box_hi[a]))
            assert _reachable_disc_paths(inst)
            assert inst.meta["obstacles"] == "boxes" and inst.meta["size"] == size
            np.testing.assert_allclose(inst.radius, 0.15)
            save_path = tmp_path / f"{inst.name}.yaml"
            from ldh_jax.instances.problem import save_instance

            save_instance(inst, save_path)
            back = load_instance(save_path)  # start/goal checks of the loader
            np.testing.assert_allclose(back.goals, inst.goals)
        assert maps[0].name.startswith(f"n{n}_b10_") and (size == 5.0) == ("_w" not in maps[0].name)


def test_mixed_teams_take_their_types_cyclically_and_keep_their_own_gaps():
    types = ("double_integrator", "double_integrator_0")
    for inst in generate_maps(9, 0.1, 3, seed=2, robot_type=types, placement="free", obstacles="boxes"):
        assert inst.robot_types == tuple(types[i % 2] for i in range(9))
        np.testing.assert_allclose(inst.radius, [0.125 if i % 2 == 0 else 0.15 for i in range(9)])
        for pts in (inst.starts[:, :2], inst.goals[:, :2]):
            d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) - inst.radius[:, None] - inst.radius[None]
            assert (d + np.eye(9) * 10).min() >= 0.15 - 1e-9


def test_cli_writes_box_maps_and_refuses_a_fractional_cell_size(tmp_path):
    r = subprocess.run([sys.executable, "-m", "ldh_jax.generate", "--robots", "4", "--obstacles", "boxes", "--size",
                        "6", "--count", "2", "--robot-type", "double_integrator_0", "--out", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    files = sorted(tmp_path.glob("*.yaml"))
    assert [f.name for f in files] == ["n4_b10_w6_s0_0000.yaml", "n4_b10_w6_s0_0001.yaml"]
    assert load_instance(files[0]).workspace_max.tolist() == [6.0, 6.0]
    r = subprocess.run([sys.executable, "-m", "ldh_jax.generate", "--size", "7.5", "--out", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--size" in r.stderr


def test_random_robots_each_get_a_type_of_their_own_that_the_file_keeps(tmp_path):
    from ldh_jax.generate import RANDOM_ROBOTS
    from ldh_jax.instances.problem import save_instance

    for placement in ("cells", "free"):
        (inst,) = generate_maps(6, 0.1, 1, seed=4, placement=placement, robot_ranges=RANDOM_ROBOTS)
        assert "_rr_" in inst.name and inst.meta["robots"] == "random"
        assert len(set(inst.robot_types)) == 6 and len(set(inst.radius.tolist())) > 1
        for values, (lo, hi) in zip((inst.radius, inst.max_velocity, inst.max_acceleration), RANDOM_ROBOTS):
            assert np.all((values >= lo) & (values <= hi))
        for pts in (inst.starts[:, :2], inst.goals[:, :2]):  # each disc by its own radius
            gap = np.linalg.norm(pts[:, None] - pts[None], axis=-1) - inst.radius[:, None] - inst.radius[None]
            assert (gap + np.eye(6) * 10).min() > 0
        save_instance(inst, tmp_path / "rr.yaml")
        back = load_instance(tmp_path / "rr.yaml")
        np.testing.assert_allclose(back.radius, inst.radius)
        np.testing.assert_allclose(back.max_acceleration, inst.max_acceleration)
    assert generate_maps(6, 0.1, 1, seed=4)[0].robot_types == ("double_integrator",) * 6  # the paper's maps as before
