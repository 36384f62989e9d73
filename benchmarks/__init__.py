"""Benchmarks: clients of the library that time it and reproduce the paper's study."""
