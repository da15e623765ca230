"""Command modules for companion.cli (one per command)."""
