"""Helpers shared by the sim_vehicles tests: a GCS-side codec, autopilot builders, free UDP ports."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from conftest import free_udp_port

from companion.core.frames import GeoPoint, LocalFrame
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from sim_vehicles.autopilot import Autopilot
from sim_vehicles.models import SimVehicle, VehicleLimits, VehicleSpec
from sim_vehicles.personalities import get_personality

PROFILES = Path(__file__).parent / "profiles"
FRAME = LocalFrame(GeoPoint(39.9, 32.8, 900.0))


def make_autopilot(
    autopilot: str = "ardupilot",
    kind: str = "fixed_wing",
    *,
    sysid: int = 1,
    role: str = "relay",
    armed: bool = True,
    up_m: float = 1000.0,
    signing: bool = False,
) -> Autopilot:
    if kind == "fixed_wing":
        lim = VehicleLimits(20.0, 40.0, 30.0, math.radians(15.0), 5.0, 5.0, 60.0)
    else:
        lim = VehicleLimits(0.0, 15.0, 10.0, math.radians(90.0), 3.0, 3.0)
    spec = VehicleSpec(sysid, f"{role}-{sysid}", role, kind, autopilot, up_m=up_m, limits=lim)  # type: ignore[arg-type]
    return Autopilot(
        SimVehicle(spec, active=armed),
        get_personality(autopilot),
        FRAME,
        armed=armed,
        signing_required=signing,
    )


@dataclass
class Gcs:
    """Talks to an :class:`Autopilot` through real MAVLink 2 bytes (encode -> vehicle codec -> handle)."""

    ap: Autopilot
    sysid: int = 255
    compid: int = 190
    key: bytes | None = None  # the GCS signs with this
    vehicle_key: bytes | None = None  # the vehicle's receive codec verifies with this
    sent: int = 0
    _tx: MavCodec = field(init=False)
    _rx: MavCodec = field(init=False)

    def __post_init__(self) -> None:
        self._tx = MavCodec(self.sysid, self.compid, signing_key=self.key)
        if self.vehicle_key is not None:
            self._rx = MavCodec(
                self.ap.sysid, 1, signing_key=self.vehicle_key, allow_unsigned=lambda _m: True
            )
        else:
            self._rx = MavCodec(self.ap.sysid, 1)

    def send(self, msg: MAVLinkMessage, t_s: float) -> list[MAVLinkMessage]:
        """Encode ``msg`` as the GCS, decode it as the vehicle would, return what the vehicle answers."""
        self.sent += 1
        decoded = self._rx.decode(self._tx.encode(msg))
        out: list[MAVLinkMessage] = []
        for m in decoded:
            out += [o.msg for o in self.ap.handle(m, t_s)]
        return out

    def command(
        self, cmd: int, *params: float, t_s: float = 1.0, target: int | None = None
    ) -> list[MAVLinkMessage]:
        p = [*params, *([0.0] * (7 - len(params)))]
        ts = self.ap.sysid if target is None else target
        return self.send(mav.MAVLink_command_long_message(ts, 1, cmd, 0, *p), t_s)

    def command_int(
        self,
        cmd: int,
        frame: int,
        p1: float,
        p2: float,
        p3: float,
        p4: float,
        lat_e7: int,
        lon_e7: int,
        z: float,
        t_s: float = 1.0,
    ) -> list[MAVLinkMessage]:
        return self.send(
            mav.MAVLink_command_int_message(
                self.ap.sysid, 1, frame, cmd, 0, 0, p1, p2, p3, p4, lat_e7, lon_e7, z
            ),
            t_s,
        )

    def set_mode(self, name: str, t_s: float = 1.0) -> int:
        mode = self.ap.p.mode(self.ap.kind, name)
        return ack_result(self.command(mav.MAV_CMD_DO_SET_MODE, *self.ap.p.set_mode_params(mode), t_s=t_s))


def ack_result(msgs: list[MAVLinkMessage]) -> int:
    acks = [m for m in msgs if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1, f"expected one COMMAND_ACK, got {[m.get_type() for m in msgs]}"
    return int(acks[0].result)


def texts(msgs: list[MAVLinkMessage]) -> list[str]:
    """STATUSTEXT texts, chunked ones (MAVLink 2 ``id`` / ``chunk_seq``) joined back together."""
    out: list[str] = []
    chunks: dict[int, list[tuple[int, str]]] = {}
    for m in msgs:
        if m.get_type() != "STATUSTEXT":
            continue
        if m.id == 0:
            out.append(str(m.text))
        else:
            if m.id not in chunks:
                out.append("")
                chunks[m.id] = []
            chunks[m.id].append((m.chunk_seq, str(m.text)))
    joined = iter("".join(t for _, t in sorted(parts)) for parts in chunks.values())
    return [t if t else next(joined) for t in out]


def of_type(msgs: list[MAVLinkMessage], name: str) -> list[MAVLinkMessage]:
    return [m for m in msgs if m.get_type() == name]


def geo(x_m: float, y_m: float, up_m: float) -> tuple[int, int, float]:
    """ENU -> (lat_e7, lon_e7, geodetic alt m) in the test frame."""
    lat, lon, alt = FRAME.to_geodetic(x_m, y_m, up_m)
    return round(float(lat) * 1e7), round(float(lon) * 1e7), float(alt)


#: the shared helpers (free ports, polling) live in conftest.py and are re-exported here
__all__ = [
    "FRAME", "PROFILES", "Gcs", "ack_result", "free_udp_port", "geo", "make_autopilot", "of_type", "texts",
]  # fmt: skip
