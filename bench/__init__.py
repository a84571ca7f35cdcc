"""Benchmarks, run as ``hilgw bench NAME --json``. Never timed inside tests."""
