"""Local NED ↔ WGS-84 conversion about a reference point (flat earth, as PX4's map
projection uses for local frames); shared by the SITL, companions and logs.  Longitudes
are wrapped to [-180, 180) and east offsets taken the short way across the antimeridian;
the reference latitude must lie within ±89.9° (``MAX_HOME_LAT_DEG``), where east still
has a finite scale."""
from __future__ import annotations

import numpy as np

EARTH_RADIUS_M = 6_371_000.0
DEFAULT_HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (Zurich)
MAX_HOME_LAT_DEG = 89.9


def ned_to_geodetic(pos_ned_m: np.ndarray, home: tuple[float, float, float]) -> np.ndarray:
    """(…, 3) NED metres → (…, 3) [lat_deg, lon_deg, alt_m (AMSL)] about ``home``."""
    lat0, lon0, alt0 = home
    p = np.asarray(pos_ned_m, dtype=np.float64)
    lat = lat0 + np.degrees(p[..., 0] / EARTH_RADIUS_M)
    lon = lon0 + np.degrees(p[..., 1] / (EARTH_RADIUS_M * np.cos(np.radians(lat0))))
    lon = (lon + 180.0) % 360.0 - 180.0          # wrapped to [-180, 180): the wire's range
    return np.stack([np.clip(lat, -90.0, 90.0), lon, alt0 - p[..., 2]], axis=-1)


def geodetic_to_ned(lla: np.ndarray, home: tuple[float, float, float]) -> np.ndarray:
    """Inverse of :func:`ned_to_geodetic`."""
    lat0, lon0, alt0 = home
    g = np.asarray(lla, dtype=np.float64)
    n = np.radians(g[..., 0] - lat0) * EARTH_RADIUS_M
    dlon = (g[..., 1] - lon0 + 180.0) % 360.0 - 180.0      # the short way across ±180°
    e = np.radians(dlon) * EARTH_RADIUS_M * np.cos(np.radians(lat0))
    return np.stack([n, e, alt0 - g[..., 2]], axis=-1)
