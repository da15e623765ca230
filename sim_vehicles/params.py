"""A small, real parameter set per personality and vehicle kind, bound to the vehicle's limits.

Names are the autopilots' own (ArduPlane 4.5: ``AIRSPEED_CRUISE``, ``AIRSPEED_MIN/MAX``,
``ROLL_LIMIT_DEG``, ``WP_LOITER_RAD``; ArduCopter ``WPNAV_SPEED`` (cm/s), ``GUID_TIMEOUT``; PX4
``FW_AIRSPD_TRIM/MIN/MAX``, ``FW_R_LIM``, ``NAV_LOITER_RAD``, ``MPC_XY_VEL_MAX``, ``COM_OF_LOSS_T``,
``COM_OBL_RC_ACT``, ``MAV_SYS_ID``). The turn limit is published as a bank-angle limit, as the
autopilots do: ``roll = atan(v_cruise * turn_rate / g)``; setting it changes the turn rate.

PARAM_VALUE carries every value in a float. ArduPilot casts integers (``PARAM_ENCODE_C_CAST``); PX4
copies their bytes (``PARAM_ENCODE_BYTEWISE``): :func:`encode_value` / :func:`decode_value` do both.
Writing the system id (``SYSID_THISMAV`` / ``MAV_SYS_ID``) is stored but, as on the real autopilots,
takes effect only after a reboot (never, in the sim).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

from companion.mavlink.dialect import mavlink as mav
from sim_vehicles.models import GRAVITY_MPS2, SimVehicle

REAL32 = mav.MAV_PARAM_TYPE_REAL32
INT32 = mav.MAV_PARAM_TYPE_INT32


def encode_value(value: float, param_type: int, bytewise: bool) -> float:
    """The float that goes in PARAM_VALUE.param_value for ``value`` of ``param_type``."""
    if param_type == REAL32:
        return float(value)
    if bytewise:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(int(value))


def decode_value(raw: float, param_type: int, bytewise: bool) -> float:
    """Inverse of :func:`encode_value` for an incoming PARAM_SET (NaN if it cannot be an integer)."""
    if param_type == REAL32:
        return float(raw)
    if bytewise:
        if not math.isfinite(raw) and not math.isnan(raw):
            return math.nan
        try:
            return float(struct.unpack("<i", struct.pack("<f", raw))[0])
        except (OverflowError, struct.error):
            return math.nan
    return float(round(raw)) if math.isfinite(raw) else math.nan


@dataclass(frozen=True)
class ParamDef:
    """One parameter: ``get`` reads the live value, ``put`` applies a checked one (or raises ValueError)."""

    name: str
    param_type: int
    low: float
    high: float
    get: Callable[[], float]
    put: Callable[[float], None]


class ParamStore:
    """Parameters of one sim vehicle, sorted by name (the order ArduPilot lists them in)."""

    def __init__(self, defs: list[ParamDef], *, bytewise: bool) -> None:
        self._defs = {d.name: d for d in sorted(defs, key=lambda d: d.name)}
        self._names = list(self._defs)
        self.bytewise = bytewise

    def __len__(self) -> int:
        return len(self._names)

    def names(self) -> list[str]:
        return list(self._names)

    def index(self, name: str) -> int:
        return self._names.index(name)

    def definition(self, name_or_index: str | int) -> ParamDef | None:
        if isinstance(name_or_index, int):
            return self._defs[self._names[name_or_index]] if 0 <= name_or_index < len(self._names) else None
        return self._defs.get(name_or_index)

    def get(self, name: str) -> float:
        return self._defs[name].get()

    def set(self, name: str, value: float) -> str:
        """Set ``name`` to ``value``; returns '' on success, else why it was refused (nothing changed)."""
        d = self._defs.get(name)
        if d is None:
            return f"unknown parameter {name!r}"
        if not math.isfinite(value):
            return f"{name}: value must be finite, got {value!r}"
        if d.param_type == INT32:
            value = float(round(value))
        if not d.low <= value <= d.high:
            return f"{name}: {value:g} out of range [{d.low:g}, {d.high:g}]"
        try:
            d.put(value)
        except ValueError as exc:
            return f"{name}: {exc}"
        return ""

    def param_value(self, name: str) -> mav.MAVLink_param_value_message:
        d = self._defs[name]
        raw = encode_value(d.get(), d.param_type, self.bytewise)
        return mav.MAVLink_param_value_message(
            name.encode("ascii"), raw, d.param_type, len(self._names), self._names.index(name)
        )


@dataclass
class AutopilotSettings:
    """Autopilot behaviour knobs that parameters control (vehicle time, SI)."""

    sysid_param: int
    guided_timeout_s: float = 3.0  # ArduCopter GUID_TIMEOUT: a velocity target lasts this long
    offboard_loss_s: float = 1.0  # PX4 COM_OF_LOSS_T (default 1.0 s)
    offboard_loss_action: int = 0  # PX4 COM_OBL_RC_ACT: 3 = RTL, 4 = LAND, else HOLD (no RC in the sim)
    takeoff_up_m: float = 100.0
    gcs_sysid: int = 255  # ArduPilot SYSID_MYGCS (stored only)
    arming_check: int = 1  # ArduPilot ARMING_CHECK (stored only: the sim's pre-arm checks always pass)


def _speed_setter(v: SimVehicle, field: str) -> Callable[[float], None]:
    def put(value: float) -> None:
        v.set_limits(**{field: value})

    return put


def _roll_get(v: SimVehicle) -> float:
    return math.degrees(v.limits.bank_limit_rad())


def _roll_put(v: SimVehicle) -> Callable[[float], None]:
    def put(deg: float) -> None:
        rate = GRAVITY_MPS2 * math.tan(math.radians(deg)) / v.limits.cruise_speed_mps
        v.set_limits(max_turn_rate_rps=rate)

    return put


def _attr(obj: object, name: str, scale: float = 1.0) -> tuple[Callable[[], float], Callable[[float], None]]:
    def get() -> float:
        return float(getattr(obj, name)) * scale

    def put(value: float) -> None:
        setattr(obj, name, value / scale)

    return get, put


def build_params(autopilot: str, v: SimVehicle, settings: AutopilotSettings) -> ParamStore:
    """The parameter set of ``autopilot`` ('ardupilot' / 'px4') for vehicle ``v``."""
    lim = v.limits
    kind = v.kind
    speed_hi = 3.0 * max(lim.max_speed_mps, 1.0)
    defs: list[ParamDef] = []

    def add(
        name: str,
        ptype: int,
        low: float,
        high: float,
        gp: tuple[Callable[[], float], Callable[[float], None]],
    ) -> None:
        defs.append(ParamDef(name, ptype, low, high, gp[0], gp[1]))

    def limit(field: str, scale: float = 1.0) -> tuple[Callable[[], float], Callable[[float], None]]:
        setter = _speed_setter(v, field)
        return (lambda: getattr(v.limits, field) * scale), (lambda x: setter(x / scale))

    sysid = _attr(settings, "sysid_param")
    if autopilot == "ardupilot":
        add("SYSID_THISMAV", INT32, 1, 255, sysid)
        add("SYSID_MYGCS", INT32, 1, 255, _attr(settings, "gcs_sysid"))
        add("ARMING_CHECK", INT32, 0, 0x7FFFFFFF, _attr(settings, "arming_check"))
        if kind == "fixed_wing":
            add("AIRSPEED_CRUISE", REAL32, 0.0, speed_hi, limit("cruise_speed_mps"))
            add("AIRSPEED_MIN", INT32, 0, speed_hi, limit("min_speed_mps"))
            add("AIRSPEED_MAX", INT32, 1, speed_hi, limit("max_speed_mps"))
            add("ROLL_LIMIT_DEG", REAL32, 5.0, 85.0, (lambda: _roll_get(v), _roll_put(v)))
            add("WP_LOITER_RAD", INT32, 0, 32767, limit("loiter_radius_m"))
            add("TKOFF_ALT", REAL32, 0.0, 10000.0, _attr(settings, "takeoff_up_m"))
        elif kind == "multirotor":
            add("WPNAV_SPEED", REAL32, 10.0, speed_hi * 100, limit("max_speed_mps", 100.0))
            add("WPNAV_ACCEL", REAL32, 50.0, 2000.0, limit("max_accel_mps2", 100.0))
            add("GUID_TIMEOUT", REAL32, 0.1, 5.0, _attr(settings, "guided_timeout_s"))
            add("PILOT_TKOFF_ALT", REAL32, 0.0, 100000.0, _attr(settings, "takeoff_up_m", 100.0))
        else:
            add("CRUISE_SPEED", REAL32, 0.0, speed_hi, limit("cruise_speed_mps"))
            add("WP_SPEED", REAL32, 0.0, speed_hi, limit("max_speed_mps"))
            add("ATC_ACCEL_MAX", REAL32, 0.0, 10.0, limit("max_accel_mps2"))
    else:
        add("MAV_SYS_ID", INT32, 1, 255, sysid)
        add("COM_OF_LOSS_T", REAL32, 0.0, 60.0, _attr(settings, "offboard_loss_s"))
        add("COM_OBL_RC_ACT", INT32, 0, 7, _attr(settings, "offboard_loss_action"))
        add("MIS_TAKEOFF_ALT", REAL32, 0.0, 10000.0, _attr(settings, "takeoff_up_m"))
        if kind == "fixed_wing":
            add("FW_AIRSPD_TRIM", REAL32, 0.5, speed_hi, limit("cruise_speed_mps"))
            add("FW_AIRSPD_MIN", REAL32, 0.5, speed_hi, limit("min_speed_mps"))
            add("FW_AIRSPD_MAX", REAL32, 0.5, speed_hi, limit("max_speed_mps"))
            add("FW_R_LIM", REAL32, 35.0, 75.0, (lambda: _roll_get(v), _roll_put(v)))
            add("NAV_LOITER_RAD", REAL32, 25.0, 1000.0, limit("loiter_radius_m"))
        elif kind == "multirotor":
            add("MPC_XY_VEL_MAX", REAL32, 0.0, speed_hi, limit("max_speed_mps"))
            add("MPC_XY_CRUISE", REAL32, 0.0, speed_hi, limit("cruise_speed_mps"))
            add("MPC_ACC_HOR", REAL32, 2.0, 15.0, limit("max_accel_mps2"))
        else:
            add("RO_SPEED_LIM", REAL32, -1.0, speed_hi, limit("max_speed_mps"))
            add("RO_ACCEL_LIM", REAL32, -1.0, 100.0, limit("max_accel_mps2"))
    return ParamStore(defs, bytewise=autopilot == "px4")
