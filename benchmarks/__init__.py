"""Benchmarks of the harness (benchmarks/run.py runs them); may import anything of the
project."""
