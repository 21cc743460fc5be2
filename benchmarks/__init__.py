"""Benchmarks of the heli3dof co-simulation master; run `python -m benchmarks.bench_loop`."""
