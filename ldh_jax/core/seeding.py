"""Per-map random streams: a map's numbers depend on the seed and its name, never on its batch."""

from __future__ import annotations

import zlib

import jax
import numpy as np


def map_key(seed: int, name: str) -> jax.Array:
    """The RNG stream of one map: fold_in(key(seed), crc32(name))."""
    return jax.random.fold_in(jax.random.key(seed), np.uint32(zlib.crc32(name.encode())))
