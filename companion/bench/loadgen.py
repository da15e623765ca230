"""Load generator for ``companion bench ingest``: a fleet's telemetry at a chosen rate, from another process.

Not the code under test. It pre-encodes, per vehicle, a realistic mix of what an autopilot streams (per
vehicle-second: HEARTBEAT 1, GLOBAL_POSITION_INT ``position_hz``, ATTITUDE 10, GPS_RAW_INT 5, VFR_HUD 2,
SYS_STATUS 1, SYSTEM_TIME 1), every vehicle flying straight at 30 m/s from its own start, stamped with a
consistent ``time_boot_ms`` on a vehicle clock ``speedup`` times the wall clock; then sends it paced to
that clock from one plain blocking UDP socket per vehicle (each system id its own source address), one
message per datagram (the worst case for the receiver). System 1 announces itself as a generic autopilot
(``MAV_AUTOPILOT_GENERIC``): the relay driver streams setpoints to it without a mode change, so the
service's guidance path runs at full rate.
"""

from __future__ import annotations

import math
import multiprocessing
import socket
import time
from typing import Any

from companion.core.frames import FastLocalFrame, GeoPoint
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.units import deg_to_e7

RATES_HZ = {
    "HEARTBEAT": 1.0,
    "ATTITUDE": 10.0,
    "GPS_RAW_INT": 5.0,
    "VFR_HUD": 2.0,
    "SYS_STATUS": 1.0,
    "SYSTEM_TIME": 1.0,
}


def per_vehicle_rate_hz(position_hz: float) -> float:
    return sum(RATES_HZ.values()) + position_hz


def _messages(sysid: int, t_s: float, frame: FastLocalFrame, kind: str) -> MAVLinkMessage:
    heading = math.radians(37.0 * sysid)
    x, y = 2000.0 * sysid + 30.0 * t_s * math.sin(heading), 30.0 * t_s * math.cos(heading)
    ms = int(t_s * 1000.0)
    if kind == "HEARTBEAT":
        ap = mav.MAV_AUTOPILOT_GENERIC if sysid == 1 else mav.MAV_AUTOPILOT_ARDUPILOTMEGA
        return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_FIXED_WING, ap, 129, 15, mav.MAV_STATE_ACTIVE, 3)
    if kind in ("GLOBAL_POSITION_INT", "GPS_RAW_INT"):
        lat, lon, alt = frame.to_geodetic(x, y, 1000.0)
        vn, ve = 30.0 * math.cos(heading), 30.0 * math.sin(heading)
        if kind == "GPS_RAW_INT":
            return mav.MAVLink_gps_raw_int_message(
                ms * 1000,
                3,
                deg_to_e7(float(lat)),
                deg_to_e7(float(lon)),
                int(alt * 1000),
                100,
                100,
                3000,
                3700,
                12,
            )
        return mav.MAVLink_global_position_int_message(
            ms,
            deg_to_e7(float(lat)),
            deg_to_e7(float(lon)),
            int(float(alt) * 1000),
            1_000_000,
            int(vn * 100),
            int(ve * 100),
            0,
            int(math.degrees(heading) * 100) % 36000,
        )
    if kind == "ATTITUDE":
        return mav.MAVLink_attitude_message(ms, 0.01, 0.02, heading, 0.0, 0.0, 0.0)
    if kind == "VFR_HUD":
        return mav.MAVLink_vfr_hud_message(30.0, 30.0, int(math.degrees(heading)) % 360, 50, 1000.0, 0.0)
    if kind == "SYS_STATUS":
        return mav.MAVLink_sys_status_message(0, 0, 0, 200, 12000, -1, -1, 0, 0, 0, 0, 0, 0)
    return mav.MAVLink_system_time_message(int(1.7e15 + t_s * 1e6), ms)


def schedule(
    n_vehicles: int, seconds: float, position_hz: float, origin: GeoPoint
) -> list[tuple[float, int, bytes]]:
    """(vehicle time, vehicle index, frame) for ``seconds`` of vehicle time, time-ordered."""
    frame = FastLocalFrame(origin)
    rates = dict(RATES_HZ, GLOBAL_POSITION_INT=position_hz)
    out: list[tuple[float, int, bytes]] = []
    for i in range(n_vehicles):
        codec = MavCodec(i + 1, 1)
        for kind, hz in rates.items():
            k = 0
            while k / hz < seconds:
                t = k / hz
                out.append((t, i, codec.encode(_messages(i + 1, t + 1e-3 * i, frame, kind))))
                k += 1
    out.sort(key=lambda r: (r[0], r[1]))
    return out


def run_sender(
    port: int,
    n_vehicles: int,
    speedup: float,
    seconds: float,
    position_hz: float,
    origin: tuple[float, float],
    result: Any,
) -> None:
    """Send ``seconds`` of vehicle time paced at ``speedup``; puts (sent, wall_s) into ``result``."""
    sched = schedule(n_vehicles, seconds, position_hz, GeoPoint(origin[0], origin[1], 0.0))
    socks = []
    for _ in range(n_vehicles):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.connect(("127.0.0.1", port))
        socks.append(s)
    sent = 0
    start = time.perf_counter()
    for t, i, data in sched:
        due = start + t / speedup
        delay = due - time.perf_counter()
        if delay > 0.0005:
            time.sleep(delay)
        try:
            socks[i].send(data)
            sent += 1
        except OSError:  # ENOBUFS / ECONNREFUSED: this is load, keep going
            pass
    wall = time.perf_counter() - start
    for s in socks:
        s.close()
    result.put((sent, wall))


def start_sender(
    port: int,
    n_vehicles: int,
    speedup: float,
    seconds: float,
    position_hz: float,
    origin: tuple[float, float],
) -> tuple[Any, Any]:
    ctx = multiprocessing.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(
        target=run_sender, args=(port, n_vehicles, speedup, seconds, position_hz, origin, q), daemon=True
    )
    p.start()
    return p, q
