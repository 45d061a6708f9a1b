"""The paper's four variants plan as they did before the project's extensions.

:mod:`tests.paper_golden` wrote ``tests/data/paper_variants.json`` (digests) and
``tests/data/paper_variants_trees.npz`` (the STEER and BOTH trees) from the code before
``PlannerConfig.extend_steps`` and ``truncate`` existed; with both at their defaults the
same maps, seed and iteration budget must give the same trees: NONE and DISTANCE bit for
bit, STEER and BOTH in structure exactly and in their floats within the steer head's
rounding (``paper_golden`` says why).
"""

from __future__ import annotations

import json

import numpy as np

from paper_golden import (BIT_EXACT, EXACT_FIELDS, FIELDS, FLOAT_TOLERANCE, PATH, TREES, digests_of, plan_results,
                          trees_of)


def test_paper_variants_plan_the_frozen_trees():
    with open(PATH) as fh:
        frozen = json.load(fh)
    results = plan_results()
    got = digests_of(results)
    for v in frozen:
        for want, have in zip(frozen[v], got[v], strict=True):
            if v in BIT_EXACT:
                assert have == want, v
            else:
                assert {k: have[k] for k in want if k != "digest"} == {k: want[k] for k in want if k != "digest"}, v
    trees = trees_of(results)
    with np.load(TREES) as frozen_trees:
        assert sorted(frozen_trees.files) == sorted(trees)
        for key in frozen_trees.files:
            want, have = frozen_trees[key], trees[key]
            assert have.shape == want.shape, key
            if key.rsplit("/", 1)[1] in EXACT_FIELDS:
                np.testing.assert_array_equal(have, want, err_msg=key)
            else:
                np.testing.assert_allclose(have, want, rtol=0, atol=FLOAT_TOLERANCE, err_msg=key)
    assert set(FIELDS) == {k.rsplit("/", 1)[1] for k in trees}
