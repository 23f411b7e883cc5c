"""Benchmark harnesses that need the runtime's internals (run by python -m benchmarks and exotutor
bench).
"""
