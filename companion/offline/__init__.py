"""Offline drivers of the flight host: the profile replay (no sockets) and the tlog replay."""
