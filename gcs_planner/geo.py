"""Local ENU metres <-> geodetic degrees around one origin (pymap3d, WGS84).

x is east, y north, z up, all in metres; z = 0 is the (flat) ground at the origin's altitude.
"""

from __future__ import annotations

from dataclasses import dataclass

import pymap3d


@dataclass(frozen=True)
class Origin:
    """Geodetic origin of the local frame."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float

    def to_json(self) -> dict[str, float]:
        return {"lat": self.lat_deg, "lon": self.lon_deg, "alt_amsl_m": self.alt_amsl_m}


def enu_to_geodetic(origin: Origin, x_m: float, y_m: float, z_m: float = 0.0) -> tuple[float, float, float]:
    """Local (east, north, up) metres -> (lat_deg, lon_deg, alt_amsl_m)."""
    lat, lon, alt = pymap3d.enu2geodetic(x_m, y_m, z_m, origin.lat_deg, origin.lon_deg, origin.alt_amsl_m)
    return float(lat), float(lon), float(alt)


def geodetic_to_enu(origin: Origin, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_amsl_m) -> local (east, north, up) metres; the inverse of enu_to_geodetic."""
    x, y, z = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_amsl_m, origin.lat_deg, origin.lon_deg, origin.alt_amsl_m)
    return float(x), float(y), float(z)
