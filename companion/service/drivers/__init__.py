"""Relay drivers: adapters of the one engagement machine, and their registry.

A driver is registered by name with the dotted path of its class, imported only when chosen (MAVSDK's
library loads only for ``--relay-driver mavsdk``). Profile validation and ``--relay-driver`` choices come
from :data:`DRIVERS`.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping, Sequence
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


def make_relay_driver(
    kind: str, relay_sysids: Sequence[int], guidance: Mapping[int, str] | None = None
) -> RelayDriver:
    """The driver of a mission's relays: :func:`make_driver` for one relay (or none); for several, one
    driver per relay behind a :class:`~companion.service.drivers.multi.MultiRelayDriver` (only drivers
    that fly a given relay, ``pymavlink``, can), each with its ``guidance`` kind (sysid -> kind).
    ParameterError naming ``relay-driver`` otherwise."""
    from companion.errors import ParameterError

    if len(relay_sysids) <= 1:
        return make_driver(kind)
    from companion.service.drivers.multi import MultiRelayDriver
    from companion.service.drivers.pymavlink import PymavlinkDriver

    if type(make_driver(kind)) is not PymavlinkDriver:
        raise ParameterError("relay-driver", f"the {kind} driver flies one relay; with "
                             f"{len(relay_sysids)} relays use pymavlink")  # fmt: skip
    kinds = guidance or {}
    return MultiRelayDriver({sid: PymavlinkDriver(sid, kinds.get(sid)) for sid in relay_sysids})


def relay_drivers(driver: RelayDriver, relay_sysids: Sequence[int]) -> dict[int, RelayDriver]:
    """sysid -> the driver of that relay (what the flight host routes fixes and paths to)."""
    from companion.service.drivers.multi import MultiRelayDriver

    if isinstance(driver, MultiRelayDriver):
        return dict(driver.drivers)
    return {sid: driver for sid in relay_sysids[:1]}
