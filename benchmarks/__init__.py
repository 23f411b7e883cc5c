"""Benchmarks: `python -m benchmarks` (or `make bench`) prints ratios against baselines run
in the same process, never absolute pass/fail thresholds."""
