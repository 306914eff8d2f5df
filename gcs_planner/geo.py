"""Local ENU metres <-> geodetic degrees around one origin (pymap3d, WGS84).

x is east, y north, z up, all in metres; z = 0 is the (flat) ground at the origin's altitude.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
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


def xy_to_lonlat(origin: Origin, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local ground points (x east, y north, z = 0) -> (lon_deg, lat_deg) arrays, as the missions convert them."""
    lat, lon, _ = pymap3d.enu2geodetic(np.asarray(x_m, float), np.asarray(y_m, float), 0.0,
                                       origin.lat_deg, origin.lon_deg, origin.alt_amsl_m)
    return np.asarray(lon, float), np.asarray(lat, float)


def lonlat_to_xy(origin: Origin, lon_deg: np.ndarray, lat_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lon_deg, lat_deg) arrays -> local (x, y) m on the plane z = 0: the inverse of xy_to_lonlat.

    A ground point's own ENU z is below the plane (the Earth curves away: -8 cm at 1 km); the point of the plane
    with the same longitude and latitude is found by a few fixed-point steps (it converges to 1e-9 m in three)."""
    lon, lat = np.asarray(lon_deg, float), np.asarray(lat_deg, float)
    alt = np.full(lon.shape, origin.alt_amsl_m)
    x = y = np.zeros(lon.shape)
    for _ in range(4):
        x, y, _z = pymap3d.geodetic2enu(lat, lon, alt, origin.lat_deg, origin.lon_deg, origin.alt_amsl_m)
        # the ellipsoidal height of the plane point above (x, y): take the next step there
        _la, _lo, alt = pymap3d.enu2geodetic(x, y, 0.0, origin.lat_deg, origin.lon_deg, origin.alt_amsl_m)
    return np.asarray(x, float), np.asarray(y, float)
