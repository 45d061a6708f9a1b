"""The learned side: local observations, the Deep Sets heads and their checkpoints, the safety layer,
and the decentralized policy's closed-loop rollout. Imports :mod:`ldh_jax.core`,
:mod:`ldh_jax.instances` and :mod:`ldh_jax.exact`."""
