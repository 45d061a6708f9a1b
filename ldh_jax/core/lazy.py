"""Work done only where it is needed, under ``vmap`` too."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ldh_jax.core.distributed import varying


def only_if(pred, fn, *operands):
    """``fn(*operands)`` where ``pred`` [] holds, zeros elsewhere, computed only when needed.

    A one-trip ``while_loop``: unbatched it runs ``fn`` only if ``pred``; vmapped over maps
    it runs once if any map's ``pred`` holds (keeping the zeros where it does not), since
    a batched ``lax.cond`` would run ``fn`` always. For work whose result is used only
    where ``pred`` holds, such as the encodings of a node whose write is dropped.
    """
    zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(fn, *operands))
    zeros = varying(zeros)

    def body(c):
        # Tied to the loop's predicate, the work is not loop-invariant: XLA would otherwise
        # hoist it out of the loop (while-loop invariant code motion) and always run it.
        go, ops = jax.lax.optimization_barrier((c[0], operands))
        return jnp.zeros_like(go), fn(*ops)

    _, out = jax.lax.while_loop(lambda c: c[0], body, (pred, zeros))
    return out


def leading_map(fn, xs, count, block: int):
    """``fn`` on the first ``count`` [] rows of ``xs`` (leading axis L) in blocks of ``block`` rows.

    ``fn`` maps a block [block, ...] to a pytree of [block, ...] arrays; the result holds its rows
    for the first ``count`` rows (rounded up to whole blocks) and zeros past them, in arrays of L
    rows. The loop's trips are ceil(count / block), so the work follows the rows in use rather
    than L (vmapped over maps, the most rows any map uses). For work whose rows past ``count``
    are dropped, such as the encodings of a segment's padded nodes.
    """
    rows = xs.shape[0]
    trips = -(-rows // block)
    padded = jnp.concatenate([xs, jnp.zeros((trips * block - rows,) + xs.shape[1:], xs.dtype)]) if trips * block > rows else xs
    shapes = jax.eval_shape(fn, padded[:block])
    out = varying(jax.tree.map(lambda s: jnp.zeros((trips * block,) + s.shape[1:], s.dtype), shapes))

    def body(c):
        i, acc = c
        part = fn(jax.lax.dynamic_slice_in_dim(padded, i * block, block))
        acc = jax.tree.map(lambda a, p: jax.lax.dynamic_update_slice_in_dim(a, p, i * block, 0), acc, part)
        return i + 1, acc

    start = varying(jnp.zeros((), jnp.int32))
    _, out = jax.lax.while_loop(lambda c: c[0] * block < count, body, (start, out))
    return jax.tree.map(lambda a: a[:rows], out)

