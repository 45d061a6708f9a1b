"""Instances and results on disk: robot types, instance and solution files (db-CBS YAML), result tables,
and plots of them. Imports only :mod:`ldh_jax.core`."""
