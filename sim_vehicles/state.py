"""What the command and guidance handlers see of an autopilot (a Protocol), so that they do not import the
:class:`~sim_vehicles.autopilot.Autopilot` that imports them: the dependency runs one way."""

from __future__ import annotations

from typing import Protocol

from companion.core.frames import LocalFrame
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from sim_vehicles.models import Kind, SimVehicle
from sim_vehicles.params import AutopilotSettings
from sim_vehicles.personalities import Mode, Personality
from sim_vehicles.protocol import STATUSTEXT_MIN_INTERVAL_S, AutopilotStats, Out, Setpoint
from sim_vehicles.streams import StreamTable


class AutopilotState(Protocol):
    vehicle: SimVehicle
    p: Personality
    frame: LocalFrame
    kind: Kind
    mode: Mode
    armed: bool
    stats: AutopilotStats
    streams: StreamTable
    settings: AutopilotSettings
    home_geo: tuple[float, float, float]
    last_fix_geo: tuple[float, float, float]
    last_setpoint: Setpoint | None
    target: Setpoint | None

    def say(self, text: str, key: str, now_s: float, severity: int = mav.MAV_SEVERITY_WARNING, *,
            interval_s: float = STATUSTEXT_MIN_INTERVAL_S) -> list[Out]: ...  # fmt: skip

    def set_mode(self, mode: Mode, now_s: float) -> tuple[int, str]: ...

    def launch_if_armed(self, up_m: float | None) -> None: ...

    def telemetry(self, msg_id: int, t_s: float) -> MAVLinkMessage | None: ...

    def autopilot_version(self) -> MAVLinkMessage: ...
