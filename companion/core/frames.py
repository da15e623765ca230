"""Geodetic <-> local ENU frame about a fixed origin (WGS-84, via pymap3d).

The local frame is east-north-up in metres. The planner works in the horizontal plane (x east, y north);
altitude is carried separately. Round trips are accurate to well under a millimetre over 500 km.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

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


# --- scalar fast path ------------------------------------------------------------------------------
# A :class:`~companion.core.frames.LocalFrame` converting *scalars* in pure Python (the replay's hot path).
#
# ``pymap3d`` spends about 1 ms per scalar geodetic conversion (numpy overhead on 0-d arrays); the replay
# converts every guidance message twice (the encoder to degE7, the sim autopilot back to ENU), which made
# geodesy 60 % of a replay. :class:`FastLocalFrame` gives the same WGS-84 results for Python floats with the
# textbook formulas (geodetic <-> ECEF <-> ENU; ECEF -> geodetic by Bowring's iteration run to convergence)
# and hands arrays to ``pymap3d`` unchanged. Agreement with pymap3d: below 1e-5 m within 1000 km and 20 km
# of altitude (tests).




_A = 6378137.0  # WGS-84 semi-major axis, m
_F = 1.0 / 298.257223563
_B = _A * (1.0 - _F)
_E2 = _F * (2.0 - _F)  # first eccentricity squared
_EP2 = _E2 / (1.0 - _E2)  # second eccentricity squared

Triple = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


def _is_scalar(*xs: Any) -> bool:
    return all(isinstance(x, float | int) for x in xs)


def geodetic_to_ecef(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    s, c = math.sin(lat), math.cos(lat)
    n = _A / math.sqrt(1.0 - _E2 * s * s)
    return (n + alt_m) * c * math.cos(lon), (n + alt_m) * c * math.sin(lon), (n * (1.0 - _E2) + alt_m) * s


def ecef_to_geodetic(x: float, y: float, z: float) -> tuple[float, float, float]:
    """Bowring's iteration (converges to float precision in 2-3 rounds for any terrestrial point)."""
    lon = math.atan2(y, x)
    p = math.hypot(x, y)
    beta = math.atan2(z, (1.0 - _F) * p)
    lat = 0.0
    for _ in range(8):
        sb, cb = math.sin(beta), math.cos(beta)
        lat_new = math.atan2(z + _EP2 * _B * sb**3, p - _E2 * _A * cb**3)
        beta_new = math.atan2((1.0 - _F) * math.sin(lat_new), math.cos(lat_new))
        done = abs(lat_new - lat) < 1e-15
        lat, beta = lat_new, beta_new
        if done:
            break
    s = math.sin(lat)
    n = _A / math.sqrt(1.0 - _E2 * s * s)
    c = math.cos(lat)
    alt = p / c - n if abs(c) > 1e-10 else abs(z) - _B
    return math.degrees(lat), math.degrees(lon), alt


class FastLocalFrame(LocalFrame):
    """Same frame and results as :class:`LocalFrame`; scalar conversions without numpy."""

    __slots__ = ()

    def _origin(self) -> tuple[float, float, float, float, float, float, float]:
        o = self.origin
        lat, lon = math.radians(o.lat_deg), math.radians(o.lon_deg)
        x0, y0, z0 = geodetic_to_ecef(o.lat_deg, o.lon_deg, o.alt_m)
        return math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon), x0, y0, z0

    def to_enu(self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike = 0.0) -> Triple:
        if not _is_scalar(lat_deg, lon_deg, alt_m):
            return super().to_enu(lat_deg, lon_deg, alt_m)
        e, n, u = self.enu_floats(float(lat_deg), float(lon_deg), float(alt_m))  # type: ignore[arg-type]
        return np.float64(e), np.float64(n), np.float64(u)  # type: ignore[return-value]

    def enu_floats(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """:meth:`to_enu` of one point as plain floats (east_m, north_m, up_m): the ingest hot path."""
        sp, cp, sl, cl, x0, y0, z0 = _origin_cache(self)
        x, y, z = geodetic_to_ecef(lat_deg, lon_deg, alt_m)
        dx, dy, dz = x - x0, y - y0, z - z0
        e = -sl * dx + cl * dy
        n = -sp * cl * dx - sp * sl * dy + cp * dz
        u = cp * cl * dx + cp * sl * dy + sp * dz
        return e, n, u

    def to_geodetic(self, east_m: ArrayLike, north_m: ArrayLike, up_m: ArrayLike = 0.0) -> Triple:
        if not _is_scalar(east_m, north_m, up_m):
            return super().to_geodetic(east_m, north_m, up_m)
        sp, cp, sl, cl, x0, y0, z0 = _origin_cache(self)
        e, n, u = float(east_m), float(north_m), float(up_m)  # type: ignore[arg-type]
        x = x0 - sl * e - sp * cl * n + cp * cl * u
        y = y0 + cl * e - sp * sl * n + cp * sl * u
        z = z0 + cp * n + sp * u
        lat, lon, alt = ecef_to_geodetic(x, y, z)
        return np.float64(lat), np.float64(lon), np.float64(alt)  # type: ignore[return-value]


_CACHE: dict[GeoPoint, tuple[float, float, float, float, float, float, float]] = {}


def _origin_cache(frame: FastLocalFrame) -> tuple[float, float, float, float, float, float, float]:
    """The origin's trigonometry and ECEF position (the frame is frozen with slots: cached by origin)."""
    got = _CACHE.get(frame.origin)
    if got is None:
        got = _CACHE[frame.origin] = frame._origin()
    return got
