"""The fleet as the service sees it: vehicles discovered by HEARTBEAT, bound to profile roles, stale/back.

A :class:`FleetVehicle` appears at the first HEARTBEAT of a system id whose sender is a vehicle (not a GCS,
not another onboard controller, autopilot not INVALID). Its identity is the (system id, component) that
sent that HEARTBEAT (:attr:`FleetVehicle.compid`): positions and modes count only from that component
(:mod:`companion.service.identity` handles the rest). Its role comes from the profile by system id.

*Expected* vehicles are the profile's (all of them when the profile lists none). An unexpected system id
is listed (:attr:`Fleet.unexpected`, role ``other``), never planned for, and kept out of iteration and
``len``; at most ``max_unexpected`` are kept as records (the rest only counted in ``unexpected_dropped``).

* *Stale*: no message of any kind for ``stale_after_s`` of service time. The estimate is not touched: it
  coasts on the Kalman prediction and the engine grows its uncertainty radius with the age
  (:class:`~companion.core.engine.RelayEngine`). A message brings it *back*.
* *Reboot*: its :class:`~companion.service.timebase.VehicleTimebase` saw ``time_boot_ms`` jump back. The
  caller resets its estimator; the vehicle record keeps its role and counts ``boots``.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from companion.core.plausibility import JumpGate
from companion.mavlink.dialect import mavlink as mav
from companion.service.drivers.autopilots import Family, VehicleClass, family, mode_name, vehicle_class
from companion.service.timebase import VehicleTimebase

_NOT_VEHICLES = {
    mav.MAV_TYPE_GCS,
    mav.MAV_TYPE_ONBOARD_CONTROLLER,
    mav.MAV_TYPE_GIMBAL,
    mav.MAV_TYPE_ADSB,
    mav.MAV_TYPE_CAMERA,
    mav.MAV_TYPE_ANTENNA_TRACKER,
    mav.MAV_TYPE_GPS,
    mav.MAV_TYPE_OSD,
    mav.MAV_TYPE_IMU,
    mav.MAV_TYPE_BATTERY,
    mav.MAV_TYPE_SERVO,
    mav.MAV_TYPE_LOG,
}


def is_vehicle_heartbeat(mav_type: int, autopilot: int) -> bool:
    """A HEARTBEAT from an autopilot of a vehicle (what discovery binds), not from a GCS or peripheral."""
    return autopilot != mav.MAV_AUTOPILOT_INVALID and mav_type not in _NOT_VEHICLES


@dataclass(slots=True)
class Fix:
    """A validated position report in the service frame: ENU m, ENU m/s, service time s; geodetic too."""

    t_s: float
    x_m: float
    y_m: float
    up_m: float
    vx_mps: float
    vy_mps: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    heading_rad: float = math.nan  # compass heading from GLOBAL_POSITION_INT.hdg (NaN if unknown)
    clock_s: float = math.nan  # the vehicle's own clock (time_boot_ms / 1000; NaN if unknown)

    @property
    def speed_mps(self) -> float:
        return math.hypot(self.vx_mps, self.vy_mps)


@dataclass
class FleetVehicle:
    sysid: int
    role: str
    compid: int = 1  # the component whose autopilot HEARTBEAT made this vehicle
    expected: bool = True
    autopilot: int = mav.MAV_AUTOPILOT_INVALID
    mav_type: int = mav.MAV_TYPE_GENERIC
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0
    discovered_s: float = math.nan
    last_heartbeat_s: float = math.nan
    last_msg_s: float = math.nan
    stale: bool = False
    boots: int = 0
    fix: Fix | None = None
    groundspeed_mps: float = math.nan
    timebase: VehicleTimebase = field(default_factory=VehicleTimebase)
    jump_gate: JumpGate = field(default_factory=JumpGate)
    counts: Counter[str] = field(default_factory=Counter)

    @property
    def family(self) -> Family:
        return family(self.autopilot)

    @property
    def vehicle_class(self) -> VehicleClass:
        return vehicle_class(self.mav_type)

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def discovered(self) -> bool:
        return math.isfinite(self.discovered_s)

    def mode_name(self) -> str:
        """A short mode label: the family's name for the custom mode, or its number."""
        if not self.discovered:
            return "-"
        return mode_name(self.family, self.vehicle_class, self.custom_mode)


@dataclass(frozen=True, slots=True)
class FleetEvent:
    """Something that happened to a vehicle: ``discovered``, ``stale``, ``back``, ``reboot``, ``unexpected``
    (an undeclared system id), ``conflict`` (another component or address claims it; ``detail`` says who),
    ``route_moved`` (its route moved on evidence; ``detail`` says why and where)."""

    kind: str
    vehicle: FleetVehicle
    t_s: float
    detail: str = ""


class Fleet:
    """Vehicles by system id; roles from the profile (``roles``: sysid -> role)."""

    def __init__(
        self,
        roles: dict[int, str],
        *,
        stale_after_s: float = 5.0,
        timebase: Callable[[], VehicleTimebase] = VehicleTimebase,
        max_unexpected: int = 16,
    ) -> None:
        if not (math.isfinite(stale_after_s) and stale_after_s > 0):
            raise ValueError(f"stale_after_s must be finite and > 0, got {stale_after_s!r}")
        self.roles = dict(roles)
        self._timebase = timebase
        self.stale_after_s = stale_after_s
        self.max_unexpected = max_unexpected
        self._vehicles: dict[int, FleetVehicle] = {}
        self.unexpected: dict[int, FleetVehicle] = {}  # undeclared system ids (bounded records)
        self.unexpected_ids: set[int] = set()  # every undeclared id heard (1..255: bounded by MAVLink)
        self.counts: Counter[str] = Counter()

    def __iter__(self) -> Iterator[FleetVehicle]:
        return iter(self._vehicles.values())

    def __len__(self) -> int:
        return len(self._vehicles)

    def get(self, sysid: int) -> FleetVehicle | None:
        v = self._vehicles.get(sysid)
        return v if v is not None else self.unexpected.get(sysid)

    def is_expected(self, sysid: int) -> bool:
        return not self.roles or sysid in self.roles

    def with_role(self, role: str) -> list[FleetVehicle]:
        return [v for v in self._vehicles.values() if v.role == role]

    def heartbeat(
        self,
        sysid: int,
        mav_type: int,
        autopilot: int,
        base_mode: int,
        custom_mode: int,
        system_status: int,
        now_s: float,
        compid: int = 1,
    ) -> FleetEvent | None:
        """Record a vehicle HEARTBEAT (from its bound component: the caller checks); returns ``discovered``
        for a new expected vehicle, ``unexpected`` for a new undeclared one, or ``back`` from stale."""
        v = self.get(sysid)
        event: FleetEvent | None = None
        if v is None:
            expected = self.is_expected(sysid)
            if not expected:
                self.unexpected_ids.add(sysid)
                if len(self.unexpected) >= self.max_unexpected:
                    self.counts["unexpected_dropped"] += 1
                    return None
            v = FleetVehicle(
                sysid, self.roles.get(sysid, "other"), compid, expected, timebase=self._timebase()
            )
            (self._vehicles if expected else self.unexpected)[sysid] = v
        if not v.discovered:
            v.discovered_s = now_s
            self.counts["discovered" if v.expected else "unexpected"] += 1
            event = FleetEvent("discovered" if v.expected else "unexpected", v, now_s)
        v.autopilot, v.mav_type, v.base_mode = autopilot, mav_type, base_mode
        v.custom_mode, v.system_status = custom_mode, system_status
        v.last_heartbeat_s = now_s
        return self.touch(v, now_s) or event

    def touch(self, v: FleetVehicle, now_s: float) -> FleetEvent | None:
        """Any message from ``v`` at ``now_s``; ``back`` when it was stale."""
        v.last_msg_s = now_s
        if v.stale:
            v.stale = False
            self.counts["back"] += 1
            return FleetEvent("back", v, now_s)
        return None

    def reboot(self, v: FleetVehicle, now_s: float) -> FleetEvent:
        v.boots += 1
        v.fix = None
        v.jump_gate.reset()
        self.counts["reboot"] += 1
        return FleetEvent("reboot", v, now_s)

    def rebind(self, v: FleetVehicle, compid: int, now_s: float, detail: str) -> FleetEvent:
        """``v``'s identity moved to another component / address on evidence (the caller moved the route):
        a fresh timebase and jump gate, no fix; the caller re-initialises its estimate."""
        v.compid = compid
        v.timebase = self._timebase()
        v.fix = None
        v.jump_gate.reset()
        self.counts["route_moved"] += 1
        return FleetEvent("route_moved", v, now_s, detail)

    def check_stale(self, now_s: float) -> list[FleetEvent]:
        """Mark vehicles silent for more than ``stale_after_s`` as stale; returns the new ``stale`` events."""
        out: list[FleetEvent] = []
        for v in [*self._vehicles.values(), *self.unexpected.values()]:
            if v.discovered and not v.stale and now_s - v.last_msg_s > self.stale_after_s:
                v.stale = True
                self.counts["stale"] += 1
                out.append(FleetEvent("stale", v, now_s))
        return out
