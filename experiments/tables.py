"""What the claims' and the sweep's tables share: a run's budget in words and bootstrap intervals over maps.

:mod:`experiments.claims` renders the documentation's generated sections, the β sweep's
among them (:func:`experiments.sweep.markdown_grid`); both read these, so neither imports
the other for them.
"""

from __future__ import annotations

import functools
import json
import math
import os
from typing import Callable

import numpy as np

from experiments.report import _num

RESAMPLES = 2000
SEED = 0


def budget_of(run_dir: str) -> str:
    """The per-map budget recorded in RUN_DIR/settings.json, in words."""
    path = os.path.join(run_dir, "settings.json")
    if not os.path.exists(path):
        return "not recorded"
    with open(path) as fh:
        s = json.load(fh)
    parts = []
    if s.get("time_limit"):
        share = "share" in str(s.get("time_budget", ""))
        parts.append(f"{s['time_limit']:g} s per map" + (" (its own share)" if share else " (one batch's clock)"))
    if s.get("max_iterations"):
        parts.append(f"{s['max_iterations']} expansions per map")
    return ", ".join(parts) or "none"


def solved(row: dict) -> bool:
    return _num(row["success"]) > 0


@functools.lru_cache(maxsize=64)
def resampled_indices(n: int, resamples: int, seed: int) -> np.ndarray:
    """[resamples, n] map indices drawn with replacement (read-only; shared by every interval over n maps).

    One draw of n per resample, as the intervals have always been drawn: a single [K, n] draw
    would pair the generator's 32-bit halves differently when n is odd.
    """
    rng = np.random.default_rng(seed)
    out = np.stack([rng.integers(0, n, n) for _ in range(resamples)])
    out.flags.writeable = False
    return out


def bootstrap(stat: Callable[[np.ndarray], np.ndarray], n: int, resamples: int = RESAMPLES,
              seed: int = SEED) -> tuple[float, float, float]:
    """(estimate, 2.5th, 97.5th percentile) of ``stat`` over resampled map indices 0..n-1.

    ``stat`` maps a ``[K, n]`` matrix of map indices (one resample per row) to ``[K]`` values,
    so the resamples are reduced in one numpy call rather than one Python call each.
    """
    if n == 0:
        return math.nan, math.nan, math.nan
    est = float(stat(np.arange(n)[None])[0])
    draws = np.asarray(stat(resampled_indices(n, resamples, seed)), float)
    draws = draws[np.isfinite(draws)]
    if not len(draws) or not math.isfinite(est):
        return est, math.nan, math.nan
    lo, hi = np.percentile(draws, [2.5, 97.5])
    return est, float(lo), float(hi)


def whole(x: float) -> str:
    """``x`` rounded to a whole number, without a negative zero."""
    text = f"{x:.0f}"
    return "0" if text == "-0" else text


def rate_ci(rows: list[dict]) -> str:
    """The solved share of ``rows`` with its 95% bootstrap interval, in percent: ``80% [60, 95]``."""
    ok = np.array([solved(r) for r in rows], float)
    est, lo, hi = bootstrap(lambda idx: ok[idx].mean(axis=-1), len(ok))
    return f"{whole(100 * est)}% [{whole(100 * lo)}, {whole(100 * hi)}]"
