"""The broker fixtures for modules that import them by this name; they live in ``tests/conftest.py``."""

from __future__ import annotations

from conftest import Broker, free_tcp_port, mosquitto_fixture, mosquitto_stopped_fixture

free_port = free_tcp_port
__all__ = ["Broker", "free_port", "mosquitto_fixture", "mosquitto_stopped_fixture"]
