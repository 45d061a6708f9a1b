"""Timing for the planner's accounts: compilation apart from planning.

JAX reports every trace, lowering and XLA compile as a time span
(``jax.monitoring``); :func:`compile_seconds` gives the length of their union within an
interval, so the driver can subtract compilation from a chunk's wall time and report it
in a column of its own. Nothing here touches compiled code.
"""

from __future__ import annotations

import dataclasses
import time

import jax

COMPILE_EVENTS = frozenset({
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
})
_compile_spans: list[tuple[float, float]] = []  # (start, end) in time.time() seconds


def _on_time_span(event: str, start: float, end: float, **_) -> None:
    if event in COMPILE_EVENTS:
        _compile_spans.append((start, end))


jax.monitoring.register_event_time_span_listener(_on_time_span)


def compile_seconds(since: float, until: float) -> float:
    """Seconds of [since, until] (``time.time()``) in which JAX traced, lowered or compiled.

    Spans nest (a jitted function traced inside another), so this is the length of their union.
    """
    total, reach = 0.0, since
    for start, end in sorted(_compile_spans):
        start, end = max(start, reach), min(end, until)
        if end > start:
            total += end - start
            reach = end
    return total


@dataclasses.dataclass(frozen=True)
class Clock:
    """The start of one batched call, on both clocks (durations; overlap with compile spans)."""

    perf: float = dataclasses.field(default_factory=time.perf_counter)
    wall: float = dataclasses.field(default_factory=time.time)

    def elapsed(self) -> float:
        return time.perf_counter() - self.perf

    def compiled(self) -> float:
        """Seconds spent compiling since the start."""
        return compile_seconds(self.wall, time.time())
