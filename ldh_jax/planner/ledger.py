"""Per-map budgets and accounts of one batched call, on the host (:class:`Ledger`).

A map's share of a chunk is the chunk's wall time (less compilation) over the maps live on its device;
``spent`` sums the shares. Two rules keep a map within ``seconds``:

* the pace rule (:meth:`Ledger.out_of_time`): a map stops when its next call, at the pace of its last
  chunk, would end past its share;
* the step cap (:meth:`Ledger.step_caps`): inside a chunk, the nodes each map's policy extensions may
  write (``Tree.steps``).

The maps of a batch step in lock-step, so a chunk's time is the batch's, not a map's: a vmapped
extension runs until its longest lane ends, and every map pays the same share of it. The cap therefore
rests on a model of the chunk, not of each map: a chunk of ``k`` calls in which the map that wrote the most
extension nodes wrote ``w`` takes ``T = a * k + b * w`` seconds. ``a`` is a call's fixed work (nearest
search, H_d, ApproxSteer's edges), ``b`` an extension node's cost in lock-step. ``a`` and ``b`` are fitted by
least squares over the batch's chunks (:func:`fit_costs`, five running sums per batch size, as a re-pack
changes the costs). Each map may then write the nodes that the tightest block's time left pays for, after
``a`` for each of the chunk's calls: every map's share stays within the time left of the map that has
least. Nodes are paid at the dearer of ``b`` and the last chunk's own node cost, as a node's cost varies
from chunk to chunk, and the cap never exceeds the bound of the last chunk's time per node (no
reservation, but a rate that holds that chunk's calls too).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np

from ldh_jax.planner.config import PlanOptions

INT32_MAX = 2**31 - 1

def fit_costs(sums: np.ndarray) -> tuple[float, float]:
    """Least-squares ``(a, b)`` of ``T = a * calls + b * nodes`` from a batch size's cost sums [5].

    Where the chunks cannot tell the two apart (a single chunk, or every chunk with the same nodes per
    call), or the fit gives a negative ``a`` or a ``b`` that is not positive (noise), the fit is ``a = 0``
    and ``b`` = the one-term least squares, an upper bound on a node's cost (it holds the calls' work
    too). No chunk has written a node: ``b = 0`` and ``a`` is the seconds per call.
    """
    kk, kw, ww, kt, wt = (float(x) for x in sums)
    if ww <= 0:
        return (kt / kk if kk > 0 else 0.0), 0.0
    det = kk * ww - kw * kw
    # Relative test: det / (kk * ww) = 1 - cos^2 of the angle between the chunks' (k) and (w) columns.
    if det > 1e-6 * kk * ww:
        a, b = (ww * kt - kw * wt) / det, (kk * wt - kw * kt) / det
        if a >= 0 and b > 0:
            return a, b
    return 0.0, wt / ww


@dataclasses.dataclass
class Ledger:
    """Per-map budgets and accounts of one batched call (``M`` = maps), and its chunks' cost model."""

    iterations: np.ndarray  # [M] int64, expansion budget of each map
    seconds: np.ndarray  # [M] float64, time budget [s] of each map's share (inf: none)
    spent: np.ndarray  # [M] float64, map_seconds so far [s]
    pace: np.ndarray  # [M] float64, each map's share of one call in its last chunk past its first [s] (else 0)
    steps: np.ndarray  # [M] int64, nodes the map's policy extensions wrote (Tree.steps) at its last chunk
    sums: dict = dataclasses.field(default_factory=dict)  # batch size -> [5] sums over its chunks of kk, kw, ww, kT, wT
    last: dict = dataclasses.field(default_factory=dict)  # batch size -> (k, w, T) of its last chunk with w > 0

    @classmethod
    def of(cls, n_maps: int, options: PlanOptions, budgets=None, seconds=None) -> "Ledger":
        default = INT32_MAX if options.max_iterations is None else int(options.max_iterations)
        iters = np.full(n_maps, default, np.int64)
        if budgets is not None:
            iters = np.minimum(iters, np.asarray(budgets, np.int64))
        limit = math.inf if options.time_limit is None else float(options.time_limit)
        secs = np.full(n_maps, limit) if seconds is None else np.minimum(limit, np.asarray(seconds, np.float64))
        if len(iters) != n_maps or len(secs) != n_maps:
            raise ValueError(f"budgets/seconds need one entry per map ({n_maps})")
        return cls(iters, secs, np.zeros(n_maps), np.zeros(n_maps), np.zeros(n_maps, np.int64))

    def charge(self, batch, seconds: float, shards: int, calls: int = 1,
               steps: Optional[np.ndarray] = None) -> None:
        """Share a chunk of ``calls`` calls and ``seconds`` among the maps live in it, per device block.

        ``batch``: the engine's batch state (``ldh_jax.planner.engine.Batch``); its slot table is read
        (``slots``, ``live``, ``iters``).

        ``steps`` [B]: the trees' ``Tree.steps`` after the chunk; the chunk (calls, the most nodes a live map's
        extensions wrote in it, seconds) joins the cost model of its batch size.
        """
        live = np.flatnonzero(batch.live)
        share = seconds / live_per_device(batch.live, shards)[live]
        maps = batch.slots[live]
        self.spent[maps] += share
        if steps is not None and len(live):
            now = np.asarray(steps, np.int64)[live]
            w, k = float((now - self.steps[maps]).max()), float(calls)
            self.steps[maps] = now
            size = len(batch.slots)
            self.sums[size] = self.sums.get(size, np.zeros(5)) + np.array([k * k, k * w, w * w, k * seconds,
                                                                            w * seconds])
            if w > 0:
                self.last[size] = (k, w, seconds)
        # A map's first chunk holds its iteration 1, the policy's rollout from the root (at 128 robots seconds
        # longer than the calls after it): it sets no pace.
        paced = batch.iters[live] > 0
        self.pace[batch.slots[live[paced]]] = share[paced] / max(calls, 1)

    def _model(self, size: int) -> Optional[tuple[float, float, float, float]]:
        """``(a, b, rate, node)`` of batch size ``size``: the fit, and its last chunk with nodes (``k, w, T``) as
        seconds per node (``T / w``) and its own node cost after the fitted calls' work (``(T - a k) / w``).
        Before its first chunk with nodes, those of the next larger size that has one (a re-pack makes chunks
        cheaper: an upper bound); None: no chunk has written a node."""
        known = sorted(s for s in self.last if s >= size)
        if not known:
            return None
        a, b = fit_costs(self.sums[known[0]])
        k, w, t = self.last[known[0]]
        return a, b, t / w, max(t - a * k, 0.0) / w

    def costs(self, size: int) -> tuple[float, float]:
        """``(a, b)``: seconds per call and per extension node of a chunk at batch size ``size`` (0, 0: unknown)."""
        model = self._model(size)
        return (0.0, 0.0) if model is None else model[:2]

    def out_of_time(self, maps: np.ndarray) -> np.ndarray:
        """[len(maps)] bool: the maps whose next call, at the pace of their last chunk, would end past their share.

        A map stops within its time share, not a call past it: a call of policy extensions at 128 robots
        takes seconds. Until a chunk after its first has run, a map's pace is 0: it gets its first call
        whatever its budget, and a second if the first left time.
        """
        return self.spent[maps] + self.pace[maps] >= self.seconds[maps]

    def step_caps(self, slots: np.ndarray, live: np.ndarray, shards: int = 1, calls: int = 1) -> np.ndarray:
        """[B] int64: each slot's limit on ``Tree.steps`` for a next chunk of ``calls`` calls (any for one not live).

        The chunk may take the time that the tightest device block can pay: its live maps times the least
        time left among them. Every map may write the nodes that time pays for, the fewer of: all of it at
        the last chunk's seconds per node, and what is left after ``a`` per call (:meth:`costs`) at the
        dearer of ``b`` and the last chunk's own node cost (a node's cost varies: crowded steps take the
        safety layer longer).
        INT32_MAX where no chunk has written a node yet or no live map has a time limit.
        """
        caps = np.full(len(slots), INT32_MAX, np.int64)
        model = self._model(len(slots))
        index = np.flatnonzero(live)
        maps = slots[index]
        timed = np.isfinite(self.seconds[maps])
        if model is None or not timed.any():
            return caps
        a, b, rate, node = model
        left = (self.seconds[maps] - self.spent[maps]) * live_per_device(live, shards)[index]
        time = max(float(left[timed].min()), 0.0)
        more = math.floor(min(time / rate, max(time - a * calls, 0.0) / max(b, node)))
        caps[index] = np.minimum(self.steps[maps] + more, INT32_MAX)
        return caps

    def capped(self, slots: np.ndarray, live: np.ndarray) -> bool:
        """Whether the live maps get a step cap: a chunk at this batch size (or a larger) wrote nodes, and a
        live map has a time limit."""
        return self._model(len(slots)) is not None and bool(np.isfinite(self.seconds[slots[live]]).any())

    def budgets(self, slots: np.ndarray, live: np.ndarray, shards: int = 1, calls: int = 1) -> np.ndarray:
        """[B, 2] int32 per slot: its map's iteration limit and step cap (0 and 0 for a slot not live)."""
        out = np.stack([self.iterations[slots], self.step_caps(slots, live, shards, calls)], -1)
        return np.where(live[:, None], out, 0).astype(np.int32)


def live_per_device(live: np.ndarray, shards: int) -> np.ndarray:
    """[B] the number of live slots in the device block of each slot (``shards`` blocks of B / shards)."""
    block = np.arange(len(live)) // (len(live) // shards)
    return np.bincount(block[live], minlength=shards)[block]
