"""WGS84 geodetic coordinates <-> local East-North-Up (ENU) metres about a fixed origin.

Exact (non-approximated) transforms through ECEF; the inverse uses Bowring's method iterated to
convergence, so a round trip is well below a millimetre anywhere on Earth. All functions are
vectorised over arrays of points.

:func:`fix_problem` says whether a fix can be on this planet (what the readers check where GPS is read);
:func:`describe_distance` words a distance for the messages that compare GPS with a map.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_B = WGS84_A * (1.0 - WGS84_F)
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
WGS84_EP2 = WGS84_E2 / (1.0 - WGS84_E2)

#: Altitude (m above the WGS84 ellipsoid) a ground vehicle's fix may have when no configuration says
#: otherwise (``sensor.gps.altitude_m`` in configs/sensor.yaml): the Dead Sea shore is at -430 m, the
#: highest roads near 5,800 m.
DEFAULT_ALTITUDE_M = (-1000.0, 10000.0)


def fix_problem(lat: float, lon: float, alt: float,
                altitude_m: tuple[float, float] = DEFAULT_ALTITUDE_M) -> str | None:
    """Why a geodetic fix (degrees, degrees, metres) cannot be on this planet -- a value that is not
    finite, a latitude outside [-90, 90], a longitude outside [-180, 180], an altitude outside
    ``altitude_m`` -- or None when it can."""
    values = {"latitude": lat, "longitude": lon, "altitude": alt}
    for name, v in values.items():
        if not np.isfinite(v):
            return f"{name} {v} is not a finite number"
    if not -90.0 <= lat <= 90.0:
        return f"latitude {lat:g} deg is outside [-90, 90]: not a place on this planet"
    if not -180.0 <= lon <= 180.0:
        return f"longitude {lon:g} deg is outside [-180, 180]: not a place on this planet"
    lo, hi = altitude_m
    if not lo <= alt <= hi:
        return (f"altitude {alt:g} m is outside [{lo:g}, {hi:g}] m (sensor.gps.altitude_m): not a "
                f"plausible place for the sensor")
    return None


def describe_distance(d_m: float) -> str:
    """``d_m`` metres in words: "850 m", "111 km", "4,867 km"."""
    return f"{d_m:,.0f} m" if d_m < 1000.0 else f"{d_m / 1000.0:,.0f} km"


def geodetic_to_ecef(lat_deg: ArrayLike, lon_deg: ArrayLike, alt: ArrayLike) -> np.ndarray:
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    alt = np.asarray(alt, dtype=np.float64)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    x = (n + alt) * np.cos(lat) * np.cos(lon)
    y = (n + alt) * np.cos(lat) * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + alt) * np.sin(lat)
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def ecef_to_geodetic(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    xyz = np.asarray(xyz, dtype=np.float64)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - WGS84_E2))
    for _ in range(6):  # converges to < 1e-12 rad in 3-4 iterations
        n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
        alt = p / np.cos(lat) - n
        lat = np.arctan2(z, p * (1.0 - WGS84_E2 * n / (n + alt)))
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    alt = p / np.cos(lat) - n
    return np.degrees(lat), np.degrees(lon), alt


@dataclass(frozen=True)
class LocalENU:
    """A local tangent plane (East, North, Up) about a fixed geodetic origin."""

    lat0: float
    lon0: float
    alt0: float = 0.0

    def _rotation(self) -> np.ndarray:
        lat, lon = np.radians(self.lat0), np.radians(self.lon0)
        sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
        return np.array([[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]])

    def to_enu(self, lat: ArrayLike, lon: ArrayLike, alt: ArrayLike) -> np.ndarray:
        """(..., 3) ENU metres of geodetic points."""
        origin = geodetic_to_ecef(self.lat0, self.lon0, self.alt0)
        d = geodetic_to_ecef(lat, lon, alt) - origin
        return d @ self._rotation().T

    def to_geodetic(self, enu: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """lat (deg), lon (deg), alt (m) of ENU points (..., 3)."""
        origin = geodetic_to_ecef(self.lat0, self.lon0, self.alt0)
        ecef = np.asarray(enu, dtype=np.float64) @ self._rotation() + origin
        return ecef_to_geodetic(ecef)
