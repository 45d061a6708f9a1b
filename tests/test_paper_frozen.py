"""The paper's four variants plan exactly as they did before the project's extensions.

:mod:`tests.paper_golden` wrote ``tests/data/paper_variants.json`` from the code before
``PlannerConfig.extend_steps`` and ``truncate`` existed; with both at their defaults the
same maps, seed and iteration budget must give the same trees, bit for bit.
"""

from __future__ import annotations

import json

from paper_golden import PATH, plan_digests


def test_paper_variants_are_bit_identical_to_the_frozen_trees():
    with open(PATH) as fh:
        frozen = json.load(fh)
    assert plan_digests() == frozen
