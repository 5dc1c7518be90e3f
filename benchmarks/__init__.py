"""Benchmarks: crowdsim-bench (sampling-rate robustness) and the performance scripts."""
