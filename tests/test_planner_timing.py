"""Compilation time apart from planning: the union of JAX's compile spans."""

import time

import jax
import jax.numpy as jnp

from ldh_jax.core import timing


def test_nested_and_overlapping_spans_count_once(monkeypatch):
    spans = [(10.0, 14.0), (11.0, 12.0), (13.0, 15.0), (20.0, 21.0)]  # union inside [10, 21]: 5 + 1
    monkeypatch.setattr(timing, "_compile_spans", spans)
    assert timing.compile_seconds(0.0, 100.0) == 6.0
    assert timing.compile_seconds(12.5, 20.5) == 2.5 + 0.5  # clipped to the interval
    assert timing.compile_seconds(15.0, 20.0) == 0.0


def test_a_new_shape_is_timed_as_compilation_and_a_cached_call_is_not():
    f = jax.jit(lambda x: jnp.sin(x) * 2)
    x = jnp.ones(37)
    w0 = time.time()
    f(x).block_until_ready()
    first = timing.compile_seconds(w0, time.time())
    w1 = time.time()
    f(x).block_until_ready()
    assert first > 0 and timing.compile_seconds(w1, time.time()) == 0.0
