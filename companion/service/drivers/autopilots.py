"""Autopilot families: what each autopilot is sent, as data behind a registry (pure: no I/O).

A family is chosen from the relay's HEARTBEAT ``autopilot``; the vehicle class from its ``type``. Each
family says, per class, which mode the companion engages and which guidance it streams (the profile's
``relay_driver.guidance`` overrides the guidance):

==========================  =================  ==============================================================
autopilot / vehicle type    mode engaged       guidance streamed (>= 2 Hz of vehicle time)
==========================  =================  ==============================================================
ArduPilot fixed-wing        GUIDED (15)        ``reposition``: COMMAND_INT DO_REPOSITION to a carrot point
(ArduPlane)                                    ahead on the planned path + DO_CHANGE_SPEED when the planned
                                               speed changes; SET_POSITION_TARGET_GLOBAL_INT carries only
                                               the altitude (ArduPlane ignores its position). Option
                                               ``mission_item``: MISSION_ITEM_INT current = 2 instead.
ArduPilot multirotor        GUIDED (4)         ``setpoint``: SET_POSITION_TARGET_GLOBAL_INT position +
(ArduCopter)                                   velocity on the planned path (feed-forward)
ArduPilot rover             GUIDED (15)        ``setpoint`` (as ArduCopter)
PX4 (any type)              OFFBOARD (main 6)  ``setpoint``; streamed *before* the mode change (PX4 refuses
                                               OFFBOARD without a live setpoint stream); fixed-wing gets a
                                               carrot position and DO_CHANGE_SPEED
other / unknown autopilot   (none requested)   ``setpoint``
==========================  =================  ==============================================================

A new autopilot is one :func:`register` call; ``steered_by`` lists the relay drivers that can steer it
(MAVSDK's offboard API steers PX4 only: ArduPlane ignores the position of a setpoint).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from companion.mavlink.dialect import mavlink as mav

Family = Literal["ardupilot", "px4", "generic"]
VehicleClass = Literal["fixed_wing", "multirotor", "ground", "other"]
GuidanceKind = Literal["setpoint", "reposition", "mission_item"]
GUIDANCE_KINDS: tuple[str, ...] = ("auto", "setpoint", "reposition", "mission_item")

_FIXED_WING = {mav.MAV_TYPE_FIXED_WING, mav.MAV_TYPE_FLAPPING_WING, mav.MAV_TYPE_KITE, mav.MAV_TYPE_PARAFOIL}
_MULTIROTOR = {
    mav.MAV_TYPE_QUADROTOR, mav.MAV_TYPE_HEXAROTOR, mav.MAV_TYPE_OCTOROTOR, mav.MAV_TYPE_TRICOPTER,
    mav.MAV_TYPE_COAXIAL, mav.MAV_TYPE_HELICOPTER, mav.MAV_TYPE_DODECAROTOR, mav.MAV_TYPE_DECAROTOR,
    mav.MAV_TYPE_GENERIC_MULTIROTOR,
}  # fmt: skip
_GROUND = {mav.MAV_TYPE_GROUND_ROVER, mav.MAV_TYPE_SURFACE_BOAT}
_FLAG = float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)


@dataclass(frozen=True, slots=True)
class ModeRequest:
    """DO_SET_MODE parameters for the guided/offboard mode, and the HEARTBEAT ``custom_mode`` it shows."""

    name: str
    param1: float
    param2: float
    param3: float
    custom_mode: int


@dataclass(frozen=True)
class AutopilotFamily:
    """One autopilot's rules: guided mode and guidance per vehicle class, mode names, who can steer it."""

    name: Family
    autopilot_ids: frozenset[int]
    guided: dict[VehicleClass, ModeRequest | None]
    guidance: dict[VehicleClass, GuidanceKind]
    needs_priming: bool = False  # a live setpoint stream must exist before the mode change
    mode_names: dict[VehicleClass, dict[int, str]] = field(default_factory=dict)
    main_mode_shift: int = 0  # PX4 packs the main mode in bits 16-23 of custom_mode
    steered_by: frozenset[str] = frozenset({"pymavlink", "replay"})

    def mode_key(self, custom_mode: int) -> int:
        return (custom_mode >> self.main_mode_shift) & 0xFF if self.main_mode_shift else custom_mode

    def mode_name(self, cls: VehicleClass, custom_mode: int) -> str:
        return self.mode_names.get(cls, {}).get(self.mode_key(custom_mode), str(custom_mode))

    def mode_of(self, cls: VehicleClass, name: str) -> int | None:
        """The custom mode number called ``name`` for this class (None: unknown name)."""
        for number, n in self.mode_names.get(cls, {}).items():
            if n == name.upper():
                return number << self.main_mode_shift if self.main_mode_shift else number
        return None


_REGISTRY: dict[str, AutopilotFamily] = {}


def register(fam: AutopilotFamily) -> AutopilotFamily:
    _REGISTRY[fam.name] = fam
    return fam


def families() -> dict[str, AutopilotFamily]:
    return dict(_REGISTRY)


def family(autopilot: int) -> Family:
    """HEARTBEAT ``autopilot`` -> the family whose mode numbers and guidance rules apply."""
    for fam in _REGISTRY.values():
        if autopilot in fam.autopilot_ids:
            return fam.name
    return "generic"


def rules(name: Family) -> AutopilotFamily:
    return _REGISTRY.get(name, _REGISTRY["generic"])


def vehicle_class(mav_type: int) -> VehicleClass:
    if mav_type in _FIXED_WING:
        return "fixed_wing"
    if mav_type in _MULTIROTOR:
        return "multirotor"
    if mav_type in _GROUND:
        return "ground"
    return "other"


def choose_guidance(fam: Family, cls: VehicleClass, override: str = "auto") -> GuidanceKind:
    """The guidance message kind for a relay (table in the module docstring); ``override`` wins."""
    if override in ("setpoint", "reposition", "mission_item"):
        return override  # type: ignore[return-value]
    return rules(fam).guidance.get(cls, "setpoint")


def guided_mode(fam: Family, cls: VehicleClass) -> ModeRequest | None:
    """GUIDED (ArduPilot: plane 15, copter 4, rover 15) or OFFBOARD (PX4); None for other autopilots."""
    return rules(fam).guided.get(cls)


def mode_matches(fam: Family, request: ModeRequest, custom_mode: int) -> bool:
    """Does a HEARTBEAT ``custom_mode`` show ``request``? (PX4: compare the main mode byte only.)"""
    r = rules(fam)
    return r.mode_key(custom_mode) == r.mode_key(request.custom_mode)


def mode_name(fam: Family, cls: VehicleClass, custom_mode: int) -> str:
    return rules(fam).mode_name(cls, custom_mode)


# --- the families ---------------------------------------------------------------------------------------
_AP_PLANE = {
    0: "MANUAL", 1: "CIRCLE", 2: "STABILIZE", 3: "TRAINING", 4: "ACRO", 5: "FBWA", 6: "FBWB", 7: "CRUISE",
    8: "AUTOTUNE", 10: "AUTO", 11: "RTL", 12: "LOITER", 13: "TAKEOFF", 14: "AVOID_ADSB", 15: "GUIDED",
    16: "INITIALISING", 17: "QSTABILIZE", 18: "QHOVER", 19: "QLOITER", 20: "QLAND", 21: "QRTL",
}  # fmt: skip
_AP_COPTER = {
    0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 7: "CIRCLE",
    9: "LAND", 16: "POSHOLD", 17: "BRAKE", 20: "GUIDED_NOGPS", 21: "SMART_RTL",
}  # fmt: skip
_AP_ROVER = {
    0: "MANUAL", 1: "ACRO", 3: "STEERING", 4: "HOLD", 5: "LOITER", 10: "AUTO", 11: "RTL", 12: "SMART_RTL",
    15: "GUIDED", 16: "INITIALISING",
}  # fmt: skip
_PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
_CLASSES: tuple[VehicleClass, ...] = ("fixed_wing", "multirotor", "ground", "other")


def _ap_guided(number: int) -> ModeRequest:
    return ModeRequest("GUIDED", _FLAG, float(number), 0.0, number)


register(AutopilotFamily(
    name="ardupilot",
    autopilot_ids=frozenset({mav.MAV_AUTOPILOT_ARDUPILOTMEGA}),
    guided={"fixed_wing": _ap_guided(15), "multirotor": _ap_guided(4), "ground": _ap_guided(15),
            "other": _ap_guided(15)},
    guidance={"fixed_wing": "reposition"},
    mode_names={"fixed_wing": _AP_PLANE, "multirotor": _AP_COPTER, "ground": _AP_ROVER},
))  # fmt: skip
_OFFBOARD = ModeRequest("OFFBOARD", _FLAG, 6.0, 0.0, 6 << 16)
register(AutopilotFamily(
    name="px4",
    autopilot_ids=frozenset({mav.MAV_AUTOPILOT_PX4}),
    guided=dict.fromkeys(_CLASSES, _OFFBOARD),
    guidance={},
    needs_priming=True,
    mode_names=dict.fromkeys(_CLASSES, _PX4_MAIN),
    main_mode_shift=16,
    steered_by=frozenset({"pymavlink", "replay", "mavsdk"}),
))  # fmt: skip
register(AutopilotFamily(name="generic", autopilot_ids=frozenset(), guided={}, guidance={}))
