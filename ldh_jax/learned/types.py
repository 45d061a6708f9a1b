"""The roles' type aliases, defined once: heuristics, dynamics and validity.

* :data:`SteerFn`: H_s, ``obs [...] -> u [..., 2]``, an acceleration per robot toward its
  target (callers clip it to the robot's bound).
* :data:`DistanceFn`: H_d, ``obs [...] -> cost-to-go [...]`` (>= 0), per robot.
* :class:`SplitHead`: a head that is also an encoder of the observation's sets plus Ψ, so
  the planner can cache each node's encodings; any other SteerFn/DistanceFn is called on
  full observations.
* :data:`PropagateFn`: ``(x [N, 4], u [N, 2], dt []) -> x' [N, 4]``.
* :data:`ValidityFn`: ``(x0, u, dt, problem) -> (x1, ok)``, one joint edge checked exactly.
"""

from __future__ import annotations

from typing import Callable, Protocol, runtime_checkable

import jax

from ldh_jax.learned.observation import Observation
from ldh_jax.instances.problem import Problem

SteerFn = Callable[[Observation], jax.Array]  # obs [...] -> u [..., 2]
DistanceFn = Callable[[Observation], jax.Array]  # obs [...] -> cost-to-go [...]
PropagateFn = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]
ValidityFn = Callable[[jax.Array, jax.Array, jax.Array, Problem], tuple[jax.Array, jax.Array]]


@runtime_checkable
class SplitHead(Protocol):
    """A SteerFn/DistanceFn split as ``fn(obs) == fn.psi(fn.encode(obs), obs.goal, obs.velocity)``.

    ``encode`` reads only the obstacle and neighbour sets (never the goal part or the
    velocity) and gives ``[..., encoding_width]``; ``psi`` maps (enc, goal [..., 4],
    velocity [..., 2]) to the head's output. Both must be pure and jit/vmap-able, and the
    object a pytree whose leaves are its parameters (e.g. :class:`ldh_jax.learned.checkpoints.HeadFn`).
    """

    encoding_width: int

    def __call__(self, obs: Observation) -> jax.Array: ...

    def encode(self, obs: Observation) -> jax.Array: ...

    def psi(self, enc: jax.Array, goal: jax.Array, velocity: jax.Array) -> jax.Array: ...
