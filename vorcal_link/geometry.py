"""WGS-84 geodesy for station-to-aircraft geometry, vectorised over leading axes.

A flat tangent plane is about 8 m off vertically at 10 km (d^2 / 2R), which is more than the
altitude error the filter cares about, so the geometry is done in ECEF and only the error
states live in the local NED frame at the aircraft.
"""

from __future__ import annotations

import numpy as np

WGS84_A = 6_378_137.0
WGS84_F = 1 / 298.257223563
WGS84_E2 = WGS84_F * (2 - WGS84_F)


def radii(lat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Meridian (M) and prime-vertical (N) radii of curvature at geodetic latitude ``lat`` (rad)."""
    s2 = np.sin(lat) ** 2
    w = np.sqrt(1 - WGS84_E2 * s2)
    return WGS84_A * (1 - WGS84_E2) / w**3, WGS84_A / w


def geodetic_to_ecef(lat: np.ndarray, lon: np.ndarray, alt: np.ndarray) -> np.ndarray:
    """ECEF position (..., 3) of geodetic latitude/longitude (rad) and ellipsoidal height (m)."""
    lat, lon, alt = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (lat, lon, alt)))
    _, n = radii(lat)
    cl = np.cos(lat)
    out = np.empty(lat.shape + (3,))  # filled in place: np.stack costs more than the arithmetic here
    out[..., 0] = (n + alt) * cl * np.cos(lon)
    out[..., 1] = (n + alt) * cl * np.sin(lon)
    out[..., 2] = (n * (1 - WGS84_E2) + alt) * np.sin(lat)
    return out


def ecef_to_ned_matrix(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    """Rotation C_e^n (..., 3, 3) taking ECEF vectors into the local North-East-Down frame."""
    lat, lon = np.broadcast_arrays(np.asarray(lat, float), np.asarray(lon, float))
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    C = np.empty(lat.shape + (3, 3))
    C[..., 0, 0], C[..., 0, 1], C[..., 0, 2] = -sl * co, -sl * so, cl
    C[..., 1, 0], C[..., 1, 1], C[..., 1, 2] = -so, co, 0.0
    C[..., 2, 0], C[..., 2, 1], C[..., 2, 2] = -cl * co, -cl * so, -sl
    return C


def ned_offset(lat0, lon0, alt0, lat, lon, alt) -> np.ndarray:
    """Vector (..., 3) from point 0 to point 1, resolved in the NED frame at point 0."""
    d = geodetic_to_ecef(lat, lon, alt) - geodetic_to_ecef(lat0, lon0, alt0)
    return np.einsum("...ij,...j->...i", ecef_to_ned_matrix(lat0, lon0), d)


def bearing_and_distance(station_lat, station_lon, station_alt, lat, lon, alt):
    """True bearing (rad, 0..2pi, clockwise from north) and horizontal distance (m) of the
    aircraft as seen from the station, in the station's local level frame."""
    return bearing_of(ned_offset(station_lat, station_lon, station_alt, lat, lon, alt))


def bearing_of(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True bearing (rad, 0..2pi, clockwise from north) and horizontal length (m) of NED vectors
    ``v`` (..., 3)."""
    return np.mod(np.arctan2(v[..., 1], v[..., 0]), 2 * np.pi), np.hypot(v[..., 0], v[..., 1])


def offset_to_geodetic(lat0, lon0, alt0, north, east, height) -> tuple:
    """Geodetic point ``north``/``east`` metres along the surface from point 0 at ellipsoidal
    height ``height``: first-order on the ellipsoid, good to centimetres at 10 km, which is all a
    simulated orbit needs (the truth is whatever this returns; geometry uses ECEF exactly)."""
    m, n = radii(np.asarray(lat0, float))
    lat = lat0 + north / m
    lon = lon0 + east / (n * np.cos(lat0))
    return lat, lon, np.broadcast_to(np.asarray(height, float), np.shape(lat)) + 0 * alt0
