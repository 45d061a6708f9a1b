"""The benchmarks: scripts that print and record timings, with the machine they ran on (``python -m experiments.bench.X``)."""
