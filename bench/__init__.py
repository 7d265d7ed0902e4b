"""Benchmarks: `make bench` runs every `bench/bench_*.py` module's `run()` and merges the results."""
import pipeline  # noqa: F401,E402  first: its CPU-dispatch pins (pipeline/numerics.py) before numpy or torch loads
