"""Conversions at the MAVLink edge: degE7, mm, cm/s, cdeg <-> SI. Nothing else in the project uses them.

MAVLink integer fields have sentinels: INT32_MAX for "unknown" lat/lon in some messages, UINT16_MAX for
unknown heading; :func:`lat_lon_from_e7` rejects those and anything out of range with ``ValueError``.
"""

from __future__ import annotations

import math

INT32_MAX = 2**31 - 1
UINT16_MAX = 2**16 - 1


def deg_to_e7(deg: float) -> int:
    return round(deg * 1e7)


def e7_to_deg(value: int) -> float:
    return value / 1e7


def lat_lon_from_e7(lat_e7: int, lon_e7: int) -> tuple[float, float]:
    """(lat, lon) in degE7 -> degrees; raises ValueError on sentinels or out-of-range values."""
    if INT32_MAX in (lat_e7, lon_e7):
        raise ValueError("lat/lon is INT32_MAX (unknown)")
    lat, lon = lat_e7 / 1e7, lon_e7 / 1e7
    if not -90.0 <= lat <= 90.0:
        raise ValueError(f"latitude {lat!r} deg out of [-90, 90]")
    if not -180.0 <= lon <= 180.0:
        raise ValueError(f"longitude {lon!r} deg out of [-180, 180]")
    return lat, lon


def m_to_mm(m: float) -> int:
    return round(m * 1000.0)


def mm_to_m(mm: int) -> float:
    return mm / 1000.0


def mps_to_cms(v: float) -> int:
    return round(v * 100.0)


def cms_to_mps(v: int) -> float:
    return v / 100.0


def rad_to_cdeg(rad: float) -> int:
    """Radians -> centidegrees in [0, 36000) (MAVLink heading convention)."""
    return round(math.degrees(rad) * 100.0) % 36000


def cdeg_to_rad(cdeg: int) -> float:
    return math.radians(cdeg / 100.0)
