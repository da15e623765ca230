"""Geodetic <-> local ENU frame about a fixed origin (WGS-84, via pymap3d).

The local frame is east-north-up in metres. The planner works in the horizontal plane (x east, y north);
altitude is carried separately. Round trips are accurate to well under a millimetre over 500 km.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymap3d
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True, slots=True)
class GeoPoint:
    """A WGS-84 position: latitude and longitude in degrees, altitude in metres above the ellipsoid."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and -90.0 <= self.lat_deg <= 90.0):
            raise ValueError(f"latitude must be within [-90, 90] degrees, got {self.lat_deg!r}")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"longitude must be within [-180, 180] degrees, got {self.lon_deg!r}")
        if not math.isfinite(self.alt_m):
            raise ValueError(f"altitude must be finite, got {self.alt_m!r}")


@dataclass(frozen=True, slots=True)
class LocalFrame:
    """ENU frame (metres) tangent to the ellipsoid at ``origin``."""

    origin: GeoPoint

    def to_enu(
        self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike = 0.0
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Geodetic (deg, deg, m) -> (east_m, north_m, up_m)."""
        o = self.origin
        e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, o.lat_deg, o.lon_deg, o.alt_m)
        return np.asarray(e, dtype=float), np.asarray(n, dtype=float), np.asarray(u, dtype=float)

    def to_geodetic(
        self, east_m: ArrayLike, north_m: ArrayLike, up_m: ArrayLike = 0.0
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(east_m, north_m, up_m) -> geodetic (lat_deg, lon_deg, alt_m)."""
        o = self.origin
        lat, lon, alt = pymap3d.enu2geodetic(east_m, north_m, up_m, o.lat_deg, o.lon_deg, o.alt_m)
        return np.asarray(lat, dtype=float), np.asarray(lon, dtype=float), np.asarray(alt, dtype=float)

    def point_to_enu(self, p: GeoPoint) -> tuple[float, float, float]:
        e, n, u = self.to_enu(p.lat_deg, p.lon_deg, p.alt_m)
        return float(e), float(n), float(u)

    def point_to_geodetic(self, east_m: float, north_m: float, up_m: float = 0.0) -> GeoPoint:
        lat, lon, alt = self.to_geodetic(east_m, north_m, up_m)
        return GeoPoint(float(lat), float(lon), float(alt))


def heading_to_yaw_enu(heading_rad: float) -> float:
    """Compass heading (0 = north, clockwise) -> ENU yaw (0 = east, counter-clockwise), radians."""
    return math.atan2(math.cos(heading_rad), math.sin(heading_rad))


def yaw_enu_to_heading(yaw_rad: float) -> float:
    """ENU yaw (0 = east, counter-clockwise) -> compass heading in [0, 2*pi) radians."""
    return (math.pi / 2.0 - yaw_rad) % (2.0 * math.pi)
