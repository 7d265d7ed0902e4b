"""Benchmarks: `make bench` runs every `bench/bench_*.py` module's `run()` and merges the results."""
