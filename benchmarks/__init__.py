"""Benchmark scripts (run as ``python benchmarks/<name>.py``); results in ``results/``."""
