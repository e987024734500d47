"""Geodetic positions of the lab's local frame: the world origin pinned to a latitude, longitude, altitude.

PX4 with external vision (mocap) and an EKF origin publishes latitude and longitude by projecting
its local NED position from the origin (``SET_GPS_GLOBAL_ORIGIN`` / ``GPS_GLOBAL_ORIGIN``). This
module does the same, on offsets north/east/down from the origin (the ENU ↔ NED conversion stays in
companion/links/frames.py):

- a local tangent plane at the origin, with the WGS84 meridian and normal radii of curvature at the
  origin's latitude (north = ΔФ·M, east = Δλ·N·cos Ф₀, up = Δh). Over a lab (tens of metres) it
  differs from the ellipsoid by well under a millimetre;
- ``geodetic_from_ned`` and ``ned_from_geodetic`` are exact inverses of each other (to the float's
  rounding), so a position sent to a ground tool and a global command aimed at it land on the same
  point: the only loss is MAVLink's integer degrees × 10⁷ (≤ 5.6 mm north, ≤ 5.6·cos Ф mm east).

Pure: numbers in, numbers out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

WGS84_A_M = 6378137.0  # semi-major axis
WGS84_E2 = 6.69437999014e-3  # first eccentricity squared
DEG_E7 = 1e7  # MAVLink's integer latitude/longitude unit: degrees × 10⁷


class GeodesyError(ValueError):
    """An origin or a geodetic position that cannot be used (says which value and why)."""


@dataclass(frozen=True, slots=True)
class GeoOrigin:
    """Where the lab's world origin (x = y = z = 0, the floor) is on the Earth."""

    latitude_deg: float
    longitude_deg: float
    altitude_m: float  # AMSL of world z = 0

    def __post_init__(self) -> None:
        problems = check_origin(self.latitude_deg, self.longitude_deg, self.altitude_m)
        if problems:
            raise GeodesyError("; ".join(problems))


def check_origin(latitude_deg: float, longitude_deg: float, altitude_m: float) -> tuple[str, ...]:
    """Every reason these numbers are no usable origin (empty: they are)."""
    problems = []
    if not (math.isfinite(latitude_deg) and -89.0 <= latitude_deg <= 89.0):
        problems.append(f"latitude must be within ±89°, got {latitude_deg!r}")  # a tangent plane at a pole has no east
    if not (math.isfinite(longitude_deg) and -180.0 <= longitude_deg <= 180.0):
        problems.append(f"longitude must be within ±180°, got {longitude_deg!r}")
    if not (math.isfinite(altitude_m) and -500.0 <= altitude_m <= 10000.0):
        problems.append(f"altitude must be within −500…10000 m AMSL, got {altitude_m!r}")
    return tuple(problems)


def _radii(origin: GeoOrigin) -> tuple[float, float]:
    """(metres per radian of latitude, metres per radian of longitude) at the origin."""
    s = math.sin(math.radians(origin.latitude_deg))
    w = 1.0 - WGS84_E2 * s * s
    meridian = WGS84_A_M * (1.0 - WGS84_E2) / w ** 1.5
    normal = WGS84_A_M / math.sqrt(w)
    return meridian, normal * math.cos(math.radians(origin.latitude_deg))


def geodetic_from_ned(origin: GeoOrigin, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
    """(latitude_deg, longitude_deg, altitude_m AMSL) of a point north/east/down of the origin."""
    m_lat, m_lon = _radii(origin)
    lon = origin.longitude_deg + math.degrees(east_m / m_lon)
    lon = (lon + 180.0) % 360.0 - 180.0 if not -180.0 <= lon <= 180.0 else lon
    return origin.latitude_deg + math.degrees(north_m / m_lat), lon, origin.altitude_m - down_m


def ned_from_geodetic(origin: GeoOrigin, latitude_deg: float, longitude_deg: float,
                      altitude_m: float) -> tuple[float, float, float]:
    """(north_m, east_m, down_m) from the origin of a geodetic point; GeodesyError if not finite."""
    if not all(math.isfinite(v) for v in (latitude_deg, longitude_deg, altitude_m)):
        raise GeodesyError(f"position not finite: {latitude_deg}, {longitude_deg}, {altitude_m}")
    m_lat, m_lon = _radii(origin)
    d_lon = math.remainder(longitude_deg - origin.longitude_deg, 360.0)
    return (math.radians(latitude_deg - origin.latitude_deg) * m_lat, math.radians(d_lon) * m_lon,
            origin.altitude_m - altitude_m)


def to_deg_e7(degrees: float) -> int:
    return int(round(degrees * DEG_E7))


def from_deg_e7(value: int) -> float:
    return value / DEG_E7


__all__ = ["DEG_E7", "GeoOrigin", "GeodesyError", "check_origin", "from_deg_e7", "geodetic_from_ned",
           "ned_from_geodetic", "to_deg_e7"]
