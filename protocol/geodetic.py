"""Flat-earth geodetic ↔ world ENU about a fixed origin: the one home of the conversion.

MAVLink's global frames carry latitude/longitude in degE7 and altitude in m (or mm); the
stack flies in world ENU metres. Both sides of the link convert here: the vehicle builds
GLOBAL_POSITION_INT, GPS_RAW_INT and HOME_POSITION with :func:`geodetic` and reads mission
items with :func:`local_of_geodetic`; the ground station encodes the mission items it uploads
with :func:`geodetic`, about the origin the vehicle reports (GPS_GLOBAL_ORIGIN,
:meth:`GeodeticOrigin.from_e7`).

The map is PX4 SITL's local-frame approximation: north = Δlat·R, east = Δlon·R·cos(lat₀) with
R = :data:`EARTH_RADIUS_M` (WGS-84 equatorial); altitude AMSL = origin altitude + world z. Both
sides of the link use this same map, so a round trip is exact up to the degE7 rounding: a
step is about 1.1 cm north and 0.75 cm east at the default origin, and a rounded position
lies within half a step of the true one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocol.frames import enu_to_ned

EARTH_RADIUS_M = 6378137.0
"""Earth radius of the flat-earth map, m (WGS-84 equatorial, as PX4's ``map_projection``)."""


@dataclass(frozen=True, slots=True)
class GeodeticOrigin:
    """Where world ENU (0, 0, 0) lies on the earth.

    Attributes:
        lat_deg: Latitude, deg.
        lon_deg: Longitude, deg.
        alt_m: Altitude AMSL of world z = 0 (the ground), m.
    """

    lat_deg: float
    lon_deg: float
    alt_m: float

    @classmethod
    def from_e7(cls, lat_e7: int, lon_e7: int, alt_mm: int) -> GeodeticOrigin:
        """The origin from a GPS_GLOBAL_ORIGIN's fields (degE7, degE7, mm AMSL)."""
        return cls(lat_e7 / 1e7, lon_e7 / 1e7, alt_mm / 1000.0)

    def to_e7(self) -> tuple[int, int, int]:
        """(lat degE7, lon degE7, alt mm AMSL): GPS_GLOBAL_ORIGIN's fields."""
        return round(self.lat_deg * 1e7), round(self.lon_deg * 1e7), round(self.alt_m * 1000.0)


PX4_SITL_ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)
"""The default origin: PX4 SITL's (Zürich, 488 m AMSL); the vehicle's ``--origin`` changes it."""


def geodetic(pos_world_m: tuple[float, float, float],
             origin: GeodeticOrigin) -> tuple[int, int, int]:
    """(lat degE7, lon degE7, alt AMSL mm) of a world ENU position, m (flat earth)."""
    north, east, _down = (float(v) for v in enu_to_ned(pos_world_m))
    lat = origin.lat_deg + math.degrees(north / EARTH_RADIUS_M)
    lon = origin.lon_deg + math.degrees(
        east / (EARTH_RADIUS_M * math.cos(math.radians(origin.lat_deg))))
    alt_mm = (origin.alt_m + pos_world_m[2]) * 1000.0
    return round(lat * 1e7), round(lon * 1e7), round(alt_mm)


def local_of_geodetic(lat_e7: int, lon_e7: int, origin: GeodeticOrigin) -> tuple[float, float]:
    """World ENU (east, north), m, of a latitude/longitude in degE7: the inverse of
    :func:`geodetic` (flat earth about ``origin``, as PX4 SITL's local frame)."""
    north = math.radians(lat_e7 / 1e7 - origin.lat_deg) * EARTH_RADIUS_M
    east = math.radians(lon_e7 / 1e7 - origin.lon_deg) * (
        EARTH_RADIUS_M * math.cos(math.radians(origin.lat_deg)))
    return east, north
