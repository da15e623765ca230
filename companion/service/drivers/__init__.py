"""Relay drivers: adapters of the one engagement machine, and their registry.

A driver is registered by name with the dotted path of its class, imported only when chosen (MAVSDK's
library loads only for ``--relay-driver mavsdk``). Profile validation and ``--relay-driver`` choices come
from :data:`DRIVERS`.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from companion.service.drivers.base import RelayDriver

DRIVERS: dict[str, str] = {
    "pymavlink": "companion.service.drivers.pymavlink:PymavlinkDriver",
    "mavsdk": "companion.service.drivers.mavsdk:MavsdkDriver",
}


def driver_names() -> tuple[str, ...]:
    return tuple(DRIVERS)


def register_driver(name: str, target: str) -> None:
    """Add a driver: ``target`` is ``"package.module:Class"`` (a no-argument constructor)."""
    DRIVERS[name] = target


def make_driver(kind: str) -> RelayDriver:
    """The driver called ``kind``; ParameterError naming the choices when there is none."""
    from companion.errors import ParameterError

    target = DRIVERS.get(kind)
    if target is None:
        choices = " or ".join(DRIVERS)
        raise ParameterError("relay-driver", f"unknown relay driver {kind!r}; expected {choices}")
    module, _, cls = target.partition(":")
    try:
        factory = getattr(importlib.import_module(module), cls)
    except ImportError as exc:
        raise ParameterError("relay-driver", f"the {kind} driver is not available: {exc}") from exc
    driver: RelayDriver = factory()
    return driver
