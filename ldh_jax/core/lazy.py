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
