import subprocess
import sys

import numpy as np
import pytest

from ldh_jax.generate import generate_maps, largest_free_region
from ldh_jax.problem import load_instance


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
