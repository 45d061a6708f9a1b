"""The throughput benchmark's synthesized trees hold valid nodes (no timings here)."""

import numpy as np

from ldh_jax.generate import generate_maps

from experiments.bench_throughput import synthetic_states


def test_synthetic_states_are_valid_joint_states():
    inst = generate_maps(4, 0.1, 1, 0)[0]
    x = synthetic_states(inst, 500, np.random.default_rng(0))
    assert x.shape == (500, 4, 4) and x.dtype == np.float32
    np.testing.assert_array_equal(x[0], inst.starts)
    p, r = x[1:, :, :2].astype(float), float(np.max(inst.radius))
    assert np.all((p >= inst.workspace_min + r) & (p <= inst.workspace_max - r))
    closest = np.clip(p[:, :, None, :], inst.box_lo, inst.box_hi)
    assert np.min(np.linalg.norm(p[:, :, None, :] - closest, axis=-1)) > r
    gaps = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=-1) + np.eye(4) * 1e9
    assert np.min(gaps) > 2 * r
    assert np.all(np.linalg.norm(x[1:, :, 2:], axis=-1) <= inst.max_velocity)
