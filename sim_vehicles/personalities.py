"""Autopilot personalities: how ArduPilot and PX4 name, number and announce their flight modes.

What is taken from the real autopilots (looked up in their sources and in MAVSDK's decoders):

* HEARTBEAT ``autopilot``: ``MAV_AUTOPILOT_ARDUPILOTMEGA`` (3) or ``MAV_AUTOPILOT_PX4`` (12); ``type`` by
  vehicle kind (fixed-wing 1, quadrotor 2, ground rover 10); ``base_mode`` always has
  ``CUSTOM_MODE_ENABLED`` (MAVSDK decodes ``custom_mode`` only then) plus ``SAFETY_ARMED`` when armed.
* ArduPilot ``custom_mode`` is the mode number of the vehicle type (ArduPlane GUIDED 15, AUTO 10,
  LOITER 12, RTL 11; ArduCopter GUIDED 4, AUTO 3, LOITER 5, RTL 6; Rover GUIDED 15, HOLD 4, AUTO 10).
  DO_SET_MODE: ``param1`` must carry ``CUSTOM_MODE_ENABLED``, ``param2`` is the number; an unknown number
  is ``MAV_RESULT_FAILED`` (``GCS_MAVLINK::_set_mode_common``).
* PX4 ``custom_mode = main_mode << 16 | sub_mode << 24`` (``px4_custom_mode.h``); DO_SET_MODE carries
  ``param2 = main_mode``, ``param3 = sub_mode`` as small integers (Commander casts them to uint8); AUTO
  with sub-mode 0 means MISSION; a refused transition is ``MAV_RESULT_TEMPORARILY_REJECTED``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from companion.mavlink.dialect import mavlink as mav
from sim_vehicles.models import Kind

Behaviour = Literal["guided", "offboard", "hold", "auto", "rtl", "takeoff", "land", "manual", "init"]
AutopilotName = Literal["ardupilot", "px4"]

_F = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
_ARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED
_MANUAL = mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
_STAB = mav.MAV_MODE_FLAG_STABILIZE_ENABLED
_GUIDED = mav.MAV_MODE_FLAG_GUIDED_ENABLED
_AUTO = mav.MAV_MODE_FLAG_AUTO_ENABLED


@dataclass(frozen=True, slots=True)
class Mode:
    """A flight mode: the name MAVProxy/QGC show, the HEARTBEAT ``custom_mode``, and what the sim does."""

    name: str
    custom_mode: int
    behaviour: Behaviour


def _table(rows: list[tuple[str, int, Behaviour]]) -> dict[int, Mode]:
    return {num: Mode(name, num, beh) for name, num, beh in rows}


_PLANE = _table(
    [
        ("MANUAL", 0, "manual"),
        ("CIRCLE", 1, "hold"),
        ("STABILIZE", 2, "manual"),
        ("TRAINING", 3, "manual"),
        ("ACRO", 4, "manual"),
        ("FBWA", 5, "manual"),
        ("FBWB", 6, "manual"),
        ("CRUISE", 7, "manual"),
        ("AUTOTUNE", 8, "manual"),
        ("AUTO", 10, "auto"),
        ("RTL", 11, "rtl"),
        ("LOITER", 12, "hold"),
        ("TAKEOFF", 13, "takeoff"),
        ("GUIDED", 15, "guided"),
        ("INITIALISING", 16, "init"),
    ]
)
_COPTER = _table(
    [
        ("STABILIZE", 0, "manual"),
        ("ACRO", 1, "manual"),
        ("ALT_HOLD", 2, "manual"),
        ("AUTO", 3, "auto"),
        ("GUIDED", 4, "guided"),
        ("LOITER", 5, "hold"),
        ("RTL", 6, "rtl"),
        ("CIRCLE", 7, "hold"),
        ("LAND", 9, "land"),
        ("POSHOLD", 16, "hold"),
        ("BRAKE", 17, "hold"),
        ("SMART_RTL", 21, "rtl"),
    ]
)
_ROVER = _table(
    [
        ("MANUAL", 0, "manual"),
        ("ACRO", 1, "manual"),
        ("STEERING", 3, "manual"),
        ("HOLD", 4, "hold"),
        ("LOITER", 5, "hold"),
        ("AUTO", 10, "auto"),
        ("RTL", 11, "rtl"),
        ("SMART_RTL", 12, "rtl"),
        ("GUIDED", 15, "guided"),
        ("INITIALISING", 16, "init"),
    ]
)


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4's HEARTBEAT ``custom_mode`` word: ``main_mode << 16 | sub_mode << 24``."""
    return (main_mode & 0xFF) << 16 | (sub_mode & 0xFF) << 24


_PX4 = _table(
    [
        ("MANUAL", px4_custom_mode(1), "manual"),
        ("ALTCTL", px4_custom_mode(2), "manual"),
        ("POSCTL", px4_custom_mode(3), "hold"),
        ("TAKEOFF", px4_custom_mode(4, 2), "takeoff"),
        ("HOLD", px4_custom_mode(4, 3), "hold"),
        ("MISSION", px4_custom_mode(4, 4), "auto"),
        ("RTL", px4_custom_mode(4, 5), "rtl"),
        ("LAND", px4_custom_mode(4, 6), "land"),
        ("ACRO", px4_custom_mode(5), "manual"),
        ("OFFBOARD", px4_custom_mode(6), "offboard"),
        ("STABILIZED", px4_custom_mode(7), "manual"),
    ]
)
_PX4_ALIASES = {"LOITER": "HOLD", "AUTO.LOITER": "HOLD", "AUTO.MISSION": "MISSION", "AUTO.RTL": "RTL"}


@dataclass(frozen=True)
class Personality:
    """Everything that differs between the ArduPilot-style and the PX4-style sim autopilot."""

    name: AutopilotName
    mav_autopilot: int
    capabilities: int
    flight_sw_version: int
    refused_result: int  # COMMAND_ACK result for "valid but not now" (arming in the air, ...)
    setpoint_frames: frozenset[int]  # SET_POSITION_TARGET_GLOBAL_INT frames honoured
    param_bytewise: bool  # PX4 packs int params bytewise into PARAM_VALUE's float; ArduPilot casts

    # --- vehicle type and mode tables -----------------------------------------------------------------
    def mav_type(self, kind: Kind) -> int:
        return int(
            {
                "fixed_wing": mav.MAV_TYPE_FIXED_WING,
                "multirotor": mav.MAV_TYPE_QUADROTOR,
                "ground": mav.MAV_TYPE_GROUND_ROVER,
            }[kind]
        )

    def modes(self, kind: Kind) -> dict[int, Mode]:
        if self.name == "px4":
            return _PX4
        return {"fixed_wing": _PLANE, "multirotor": _COPTER, "ground": _ROVER}[kind]

    def mode(self, kind: Kind, name: str) -> Mode:
        """The mode called ``name`` (case-insensitive; PX4 also accepts LOITER for HOLD). KeyError if none."""
        key = name.upper()
        if self.name == "px4":
            key = _PX4_ALIASES.get(key, key)
        for m in self.modes(kind).values():
            if m.name == key:
                return m
        raise KeyError(f"{self.name} {kind} has no mode {name!r}")

    def mode_for(self, kind: Kind, behaviour: Behaviour) -> Mode:
        """The canonical mode with ``behaviour`` (GUIDED/OFFBOARD, LOITER/HOLD, AUTO/MISSION, RTL...)."""
        preferred = {
            "ardupilot": {
                "guided": "GUIDED",
                "hold": "LOITER",
                "auto": "AUTO",
                "rtl": "RTL",
                "takeoff": "TAKEOFF",
                "land": "LAND",
                "manual": "MANUAL",
            },
            "px4": {
                "offboard": "OFFBOARD",
                "guided": "OFFBOARD",
                "hold": "HOLD",
                "auto": "MISSION",
                "rtl": "RTL",
                "takeoff": "TAKEOFF",
                "land": "LAND",
                "manual": "MANUAL",
            },
        }[self.name]
        if kind == "ground" and self.name == "ardupilot" and behaviour == "hold":
            return self.mode(kind, "HOLD")
        if kind == "multirotor" and self.name == "ardupilot" and behaviour == "manual":
            return self.mode(kind, "STABILIZE")
        return self.mode(kind, preferred[behaviour])

    def initial_mode(self, kind: Kind, role: str, scripted: bool) -> Mode:
        """Scripted vehicles fly AUTO/MISSION; guided trackers wait in GUIDED (ArduPilot) or HOLD (PX4:
        OFFBOARD needs a setpoint stream first); the relay loiters until the service takes it."""
        if scripted:
            return self.mode_for(kind, "auto")
        if role == "tracker" and self.name == "ardupilot":
            return self.mode_for(kind, "guided")
        return self.mode_for(kind, "hold")

    # --- DO_SET_MODE / SET_MODE -----------------------------------------------------------------------
    def mode_from_command(
        self, kind: Kind, base_mode: float, p2: float, p3: float
    ) -> tuple[Mode | None, int]:
        """Decode DO_SET_MODE parameters: (mode, MAV_RESULT). ``mode`` is None when the result is not
        ACCEPTED."""
        if not (math.isfinite(base_mode) and math.isfinite(p2)):
            return None, mav.MAV_RESULT_DENIED
        if not math.isfinite(p3):
            p3 = 0.0  # MAVSDK sends NaN for unused parameters; PX4's uint8 cast makes it 0
        base = int(base_mode) & 0xFF
        modes = self.modes(kind)
        if self.name == "ardupilot":
            if not base & _F:
                return None, mav.MAV_RESULT_DENIED
            m = modes.get(int(p2)) if p2 >= 0 else None
            return (m, mav.MAV_RESULT_ACCEPTED) if m is not None else (None, mav.MAV_RESULT_FAILED)
        if base & _F:
            main, sub = int(p2) & 0xFF, int(p3) & 0xFF
            if main == 4 and sub == 0:
                sub = 4  # AUTO without a sub-mode is MISSION
            word = px4_custom_mode(main, sub if main == 4 else 0)
        elif base & _AUTO:
            word = px4_custom_mode(4, 4)
        elif base & _MANUAL:
            word = px4_custom_mode(3 if base & _GUIDED else 7 if base & _STAB else 1)
        else:
            return None, mav.MAV_RESULT_DENIED
        m = modes.get(word)
        return (m, mav.MAV_RESULT_ACCEPTED) if m is not None else (None, mav.MAV_RESULT_TEMPORARILY_REJECTED)

    def set_mode_params(self, mode: Mode) -> tuple[float, float, float]:
        """DO_SET_MODE (param1, param2, param3) that selects ``mode`` on this autopilot (for clients)."""
        if self.name == "ardupilot":
            return float(_F), float(mode.custom_mode), 0.0
        return float(_F), float((mode.custom_mode >> 16) & 0xFF), float((mode.custom_mode >> 24) & 0xFF)

    # --- HEARTBEAT ------------------------------------------------------------------------------------
    def base_mode(self, mode: Mode, armed: bool) -> int:
        b = mode.behaviour
        if b == "init":
            flags = 0
        elif b == "manual":
            flags = _MANUAL if mode.name == "MANUAL" else _MANUAL | _STAB
        elif self.name == "px4" and mode.name == "POSCTL":
            flags = _MANUAL | _STAB | _GUIDED
        elif self.name == "px4":
            flags = _AUTO | _STAB | _GUIDED
        else:
            flags = _GUIDED | _STAB | _MANUAL  # ArduPilot: stick mixing keeps MANUAL_INPUT set
        if armed and b != "init":
            flags |= _ARMED
        return int(flags | _F)


_COMMON_CAPS = (
    mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
)


def _version(major: int, minor: int, patch: int) -> int:
    """``flight_sw_version``: major << 24 | minor << 16 | patch << 8 | 255 (official release)."""
    return major << 24 | minor << 16 | patch << 8 | 255


ARDUPILOT = Personality(
    name="ardupilot",
    mav_autopilot=mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
    capabilities=_COMMON_CAPS | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
    flight_sw_version=_version(4, 5, 7),
    refused_result=mav.MAV_RESULT_FAILED,
    setpoint_frames=frozenset({0, 5, 3, 6, 10, 11}),
    param_bytewise=False,
)
PX4 = Personality(
    name="px4",
    mav_autopilot=mav.MAV_AUTOPILOT_PX4,
    capabilities=_COMMON_CAPS | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
    flight_sw_version=_version(1, 15, 0),
    refused_result=mav.MAV_RESULT_TEMPORARILY_REJECTED,
    setpoint_frames=frozenset({5, 6, 11}),  # PX4 docs: GLOBAL_INT, GLOBAL_RELATIVE_ALT_INT, TERRAIN_ALT_INT
    param_bytewise=True,
)


def get_personality(name: str) -> Personality:
    try:
        return {"ardupilot": ARDUPILOT, "px4": PX4}[name]
    except KeyError:
        raise ValueError(f"unknown autopilot personality {name!r}; expected 'ardupilot' or 'px4'") from None
