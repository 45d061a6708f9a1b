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
