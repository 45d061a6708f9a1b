"""The shipped steer head must keep steering: closed-loop success on a fixed set of maps.

The maps are held-out generated maps (the evaluation seed, which no training set uses).
The floors sit a little below what the shipped head measured on exactly these maps
(``ldh_jax/pretrained/CARD.md`` gives the 100-map figures), so a worse head cannot ship
unnoticed, and the control beside it shows that the maps are not trivial.
"""

from __future__ import annotations

import numpy as np
from jax.tree_util import Partial

from ldh_jax.generate import generate_maps
from ldh_jax.learned.checkpoints import load_head, pretrained_dir
from ldh_jax.planner.heuristics import pd_steer
from ldh_jax.learned.policy import RolloutConfig
from ldh_jax.learned.safety import SafetyConfig
from ldh_jax.generate import EVAL_SEED
from ldh_jax.learned.policy import rollout_instances

MAPS = 16
# Measured with the shipped head (steer_big) on these 16 maps: 15 with the safety layer, 14
# without it (the PD control behind the same layer: 10). The head before it: 15 and 7.
FLOOR_SAFE = 13  # with the safety layer
FLOOR_PLAIN = 12  # without it


def _successes(policy, safety: bool, obs_cfg) -> int:
    maps = generate_maps(4, 0.1, MAPS, EVAL_SEED)
    cfg = RolloutConfig(obs=obs_cfg, safety=SafetyConfig() if safety else None)
    return int(np.sum([bool(r.success) for r, _ in rollout_instances(policy, maps, cfg, batch=MAPS)]))


def test_shipped_steer_head_finishes_maps_alone():
    head = load_head(pretrained_dir("steer"), "steer")
    safe = _successes(head.fn, True, head.obs_cfg)
    plain = _successes(head.fn, False, head.obs_cfg)
    control = _successes(Partial(pd_steer), True, head.obs_cfg)
    assert safe >= FLOOR_SAFE, f"shipped head with the safety layer: {safe}/{MAPS} maps"
    assert plain >= FLOOR_PLAIN, f"shipped head alone: {plain}/{MAPS} maps"
    assert safe > control, f"the head ({safe}/{MAPS}) must beat the PD control behind the same layer ({control})"
