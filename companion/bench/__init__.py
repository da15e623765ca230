"""Offline benchmarks shared by the `companion bench` commands."""
