"""The robot model and its exact checks: swept-disc geometry, the Euler double integrator and its edge
check, moving obstacles, and the two validators (jitted float32 and the float64 NumPy reference).
Imports :mod:`ldh_jax.core` and :mod:`ldh_jax.instances`."""
