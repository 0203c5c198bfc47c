"""Benchmarks: a registry of named measurements and the report they regenerate."""
