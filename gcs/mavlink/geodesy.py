"""Geodetic positions <-> the mission's local ENU frame (docs/method.md §2, §7).

The mission frame is local East-North-Up about a geodetic origin (WGS-84 latitude,
longitude in degrees, height in metres): x east, y north, z up, metres. The
conversion uses pymap3d (``geodetic2enu`` / ``enu2geodetic``, WGS-84 ellipsoid).

Vertical datum: the origin's ``alt_m`` is a height above the WGS-84 ellipsoid (as in
the mission file), while MAVLink's ``GLOBAL_POSITION_INT.alt``, ``HOME_POSITION.altitude``
and ``GPS_GLOBAL_ORIGIN.altitude`` are altitudes above mean sea level. The two differ by
the geoid undulation N (``h = H_msl + N``, up to about +-100 m). Every MAVLink altitude
passed to this module is converted with ``h = alt + origin.geoid_undulation_m``; with the
default N = 0 the vehicles are assumed to report in the origin's own datum (true of a
simulator that converts with :func:`enu_to_geodetic` about the same origin, and of SITL
when the origin altitude is taken from the vehicle). A wrong N shifts every z by the
same amount, so check the vehicles' z on the ground before take-off.

Scalar and array forms: the plain functions take and return floats (one message at a
time, the live station); ``*_array`` are the same conversions on numpy arrays (a whole
log, the replay), with the same operation order, so a replay rebuilds the station's
numbers to the bit. :class:`EnuToGeodetic` is the inverse in plain floats for the mock
vehicle's GLOBAL_POSITION_INT. Every WGS-84 constant lives here.

Velocities: MAVLink NED components (north, east, down) map to ENU as
``(e, n, u) = (v_east, v_north, -v_down)``. Over a mission area (kilometres) the ENU
axes at the vehicle and at the origin differ by less than 2e-4 rad, so velocities are
not rotated.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import pymap3d

from ..types import FloatArray

WGS84_A = 6378137.0
"""WGS-84 semi-major axis, m."""
WGS84_F = 1.0 / 298.257223563
"""WGS-84 flattening."""
WGS84_B = WGS84_A * (1.0 - WGS84_F)
"""WGS-84 semi-minor axis, m."""
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
"""WGS-84 first eccentricity squared, 1 - b^2/a^2."""
WGS84_EP2 = (WGS84_A * WGS84_A) / (WGS84_B * WGS84_B) - 1.0
"""WGS-84 second eccentricity squared, a^2/b^2 - 1."""

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]
"""Rows of a 3x3 matrix."""

__all__ = [
    "EnuToGeodetic",
    "MissionOrigin",
    "ned_to_enu_map",
    "enu_to_geodetic",
    "geodetic_to_enu",
    "geodetic_to_enu_array",
    "local_ned_to_enu",
    "local_ned_to_enu_array",
    "ned_velocity_to_enu",
]


@dataclass(frozen=True)
class MissionOrigin:
    """Geodetic origin of the common mission ENU frame."""

    lat_deg: float
    """Latitude, degrees (WGS-84)."""
    lon_deg: float
    """Longitude, degrees (WGS-84)."""
    alt_m: float
    """Height of the origin above the WGS-84 ellipsoid, metres."""
    geoid_undulation_m: float = 0.0
    """Geoid height N at the mission area, metres: added to the vehicles' MAVLink (AMSL)
    altitudes to get ellipsoidal heights. 0 means they report in the origin's datum."""

    def __post_init__(self) -> None:
        if not -90.0 <= self.lat_deg <= 90.0 or not -180.0 <= self.lon_deg <= 180.0:
            raise ValueError(f"origin ({self.lat_deg}, {self.lon_deg}) is not a valid latitude/longitude in degrees")


def geodetic_to_enu(lat_deg: float, lon_deg: float, alt_m: float, origin: MissionOrigin) -> tuple[float, float, float]:
    """A MAVLink position (degrees, degrees, altitude AMSL in metres) to mission ENU
    (east, north, up) in metres."""
    h = alt_m + origin.geoid_undulation_m
    e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, h, origin.lat_deg, origin.lon_deg, origin.alt_m)
    return float(e), float(n), float(u)


def geodetic_to_enu_array(
    lat_deg: FloatArray, lon_deg: FloatArray, alt_m: FloatArray, origin: MissionOrigin
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`geodetic_to_enu` of arrays (one shape): (east, north, up) in m."""
    e, n, u = pymap3d.geodetic2enu(
        lat_deg, lon_deg, alt_m + origin.geoid_undulation_m, origin.lat_deg, origin.lon_deg, origin.alt_m
    )
    return np.asarray(e, dtype=float), np.asarray(n, dtype=float), np.asarray(u, dtype=float)


def enu_to_geodetic(east: float, north: float, up: float, origin: MissionOrigin) -> tuple[float, float, float]:
    """Mission ENU (metres) to (latitude deg, longitude deg, MAVLink altitude AMSL m);
    the inverse of :func:`geodetic_to_enu`."""
    lat, lon, h = pymap3d.enu2geodetic(east, north, up, origin.lat_deg, origin.lon_deg, origin.alt_m)
    return float(lat), float(lon), float(h) - origin.geoid_undulation_m


def ned_velocity_to_enu(v_north: float, v_east: float, v_down: float) -> tuple[float, float, float]:
    """NED velocity components to ENU (east, north, up), same units."""
    return v_east, v_north, -v_down


def local_ned_to_enu(
    north: float,
    east: float,
    down: float,
    vehicle_origin: tuple[float, float, float],
    origin: MissionOrigin,
) -> tuple[float, float, float]:
    """A vehicle's LOCAL_POSITION_NED (metres about its own EKF origin) to mission ENU.

    ``vehicle_origin`` is that vehicle's (lat deg, lon deg, altitude AMSL m), e.g. from
    its GPS_GLOBAL_ORIGIN. Vehicles' local frames differ: never use one vehicle's local
    position with another's origin.
    """
    lat0, lon0, alt0 = vehicle_origin
    north, east, down = float(north), float(east), float(down)  # MAVLink fields arrive as float32
    (m0, m1, m2), t = ned_to_enu_map(
        float(lat0), float(lon0), float(alt0) + origin.geoid_undulation_m, origin.lat_deg, origin.lon_deg, origin.alt_m
    )
    return (
        t[0] + m0[0] * north + m0[1] * east + m0[2] * down,
        t[1] + m1[0] * north + m1[1] * east + m1[2] * down,
        t[2] + m2[0] * north + m2[1] * east + m2[2] * down,
    )


def local_ned_to_enu_array(
    north: FloatArray,
    east: FloatArray,
    down: FloatArray,
    vehicle_origin: tuple[FloatArray, FloatArray, FloatArray],
    origin: MissionOrigin,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`local_ned_to_enu` of arrays (M,): the same affine map per distinct vehicle
    origin (lat deg, lon deg, altitude AMSL m; arrays (M,)) and the same operation order,
    so the result equals the scalar form's to the bit."""
    lat0, lon0, alt0 = (np.asarray(a, dtype=np.float64) for a in vehicle_origin)
    e, n, u = (np.empty_like(np.asarray(north, dtype=np.float64)) for _ in range(3))
    keys = np.stack([lat0, lon0, alt0], axis=1)
    for key in np.unique(keys, axis=0):
        sel = np.all(keys == key, axis=1)
        (m0, m1, m2), t = ned_to_enu_map(
            float(key[0]),
            float(key[1]),
            float(key[2]) + origin.geoid_undulation_m,
            origin.lat_deg,
            origin.lon_deg,
            origin.alt_m,
        )
        N, E, D = north[sel], east[sel], down[sel]
        e[sel] = t[0] + m0[0] * N + m0[1] * E + m0[2] * D
        n[sel] = t[1] + m1[0] * N + m1[1] * E + m1[2] * D
        u[sel] = t[2] + m2[0] * N + m2[1] * E + m2[2] * D
    return e, n, u


def _frame(lat_deg: float, lon_deg: float, h: float) -> tuple[Vec3, Mat3]:
    """ECEF position of a geodetic point and its local east, north, up axes in ECEF."""
    la, lo = math.radians(lat_deg), math.radians(lon_deg)
    sla, cla, slo, clo = math.sin(la), math.cos(la), math.sin(lo), math.cos(lo)
    n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * sla * sla)
    o = ((n + h) * cla * clo, (n + h) * cla * slo, (n * (1.0 - WGS84_E2) + h) * sla)
    return o, ((-slo, clo, 0.0), (-sla * clo, -sla * slo, cla), (cla * clo, cla * slo, sla))


@functools.lru_cache(maxsize=4096)
def ned_to_enu_map(lat0: float, lon0: float, h0: float, lat: float, lon: float, h: float) -> tuple[Mat3, Vec3]:
    """The exact affine map from NED about (lat0, lon0, h0) to ENU about (lat, lon, h):
    both frames are rigid transforms of ECEF, so ned2geodetic followed by geodetic2enu is
    this matrix and offset (to rounding), without the geodetic round trip. Angles in
    degrees, heights in m (ellipsoid); returns (M, t) with enu = M ned + t, m."""
    ov, (ev, nv, uv) = _frame(lat0, lon0, h0)
    om, axes = _frame(lat, lon, h)
    dv: Vec3 = (-uv[0], -uv[1], -uv[2])  # NED basis vectors in ECEF: nv, ev, dv
    d: Vec3 = (ov[0] - om[0], ov[1] - om[1], ov[2] - om[2])

    def row(ax: Vec3) -> Vec3:
        return (_dot(ax, nv), _dot(ax, ev), _dot(ax, dv))

    M: Mat3 = (row(axes[0]), row(axes[1]), row(axes[2]))
    t: Vec3 = (_dot(axes[0], d), _dot(axes[1], d), _dot(axes[2], d))
    return M, t


def _dot(a: Vec3, b: Vec3) -> float:
    """a . b (summed in index order)."""
    return float(sum(a[i] * b[i] for i in range(3)))


class EnuToGeodetic:
    """ENU metres about a fixed geodetic origin -> (lat deg, lon deg, alt m), WGS-84.

    The same conversion as ``pymap3d.enu2geodetic`` (to 1e-13 deg and 1e-8 m within
    kilometres of the origin, checked in the tests) in plain floats, about 1.5 us instead
    of 200 us: ENU -> ECEF with the origin's rotation (:func:`_frame`), then Heikkinen's
    closed-form ECEF -> geodetic (no iteration). Not defined at the poles themselves.
    """

    def __init__(self, lat0: float, lon0: float, h0: float) -> None:
        self._o, axes = _frame(lat0, lon0, h0)
        (e0, e1, e2), (n0, n1, n2), (u0, u1, u2) = axes
        self._r = ((e0, n0, u0), (e1, n1, u1), (e2, n2, u2))  # columns: the ENU axes in ECEF

    def __call__(self, e: float, n: float, u: float) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m) of the point ``(e, n, u)`` m ENU."""
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._r
        X = self._o[0] + r00 * e + r01 * n + r02 * u
        Y = self._o[1] + r10 * e + r11 * n + r12 * u
        Z = self._o[2] + r20 * e + r21 * n + r22 * u
        a, b, e2 = WGS84_A, WGS84_B, WGS84_E2
        p2 = X * X + Y * Y
        p = math.sqrt(p2)
        F = 54.0 * b * b * Z * Z
        G = p2 + (1.0 - e2) * Z * Z - e2 * (a * a - b * b)
        c = e2 * e2 * F * p2 / (G * G * G)
        s = (1.0 + c + math.sqrt(c * c + 2.0 * c)) ** (1.0 / 3.0)
        k = s + 1.0 + 1.0 / s
        P = F / (3.0 * k * k * G * G)
        Q = math.sqrt(1.0 + 2.0 * e2 * e2 * P)
        r0 = -(P * e2 * p) / (1.0 + Q) + math.sqrt(
            0.5 * a * a * (1.0 + 1.0 / Q) - P * (1.0 - e2) * Z * Z / (Q * (1.0 + Q)) - 0.5 * P * p2
        )
        t = p - e2 * r0
        U = math.sqrt(t * t + Z * Z)
        V = math.sqrt(t * t + (1.0 - e2) * Z * Z)
        z0 = b * b * Z / (a * V)
        return (
            math.degrees(math.atan((Z + WGS84_EP2 * z0) / p)),
            math.degrees(math.atan2(Y, X)),
            U * (1.0 - b * b / (a * V)),
        )
