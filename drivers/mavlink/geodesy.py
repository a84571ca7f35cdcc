"""WGS-84 geodesy: geodetic ⇄ ECEF ⇄ a local East-North-Up tangent plane.

The local frame W of the gateway is ENU about a configured geodetic origin
(``hilmsg.frames``). Heights are *ellipsoidal* (above the WGS-84 ellipsoid);
MAVLink's ``alt`` fields are above mean sea level, so the driver adds the
geoid undulation N it is configured with (``h = H_msl + N``) before calling here.

Constants: NIMA TR8350.2 (WGS-84): a = 6 378 137 m, 1/f = 298.257223563.
Pure math on floats; exact to well below a millimetre within the troposphere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hilmsg.errors import ConfigError
from hilmsg.frames import Vec3

WGS84_A_M = 6_378_137.0
WGS84_F = 1.0 / 298.257223563
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared


def geodetic_to_ecef(lat_deg: float, lon_deg: float, h_m: float) -> Vec3:
    """ECEF position (m) of a point given in degrees and ellipsoidal height (m)."""
    lat = math.radians(lat_deg)
    lon = math.radians(lon_deg)
    s, c = math.sin(lat), math.cos(lat)
    n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * s * s)  # prime-vertical radius of curvature
    return (
        (n + h_m) * c * math.cos(lon),
        (n + h_m) * c * math.sin(lon),
        (n * (1.0 - WGS84_E2) + h_m) * s,
    )


def ecef_to_geodetic(x_m: float, y_m: float, z_m: float) -> tuple[float, float, float]:
    """``(lat_deg, lon_deg, h_m)`` of an ECEF point.

    Fixed-point iteration on the latitude with the height written as
    ``p·cos φ + z·sin φ − a·sqrt(1 − e² sin² φ)``, which stays well conditioned
    at the poles; converges to 1e-15 rad in a few iterations near the surface.
    """
    lon = math.atan2(y_m, x_m)
    p = math.hypot(x_m, y_m)
    lat = math.atan2(z_m, p * (1.0 - WGS84_E2))
    for _ in range(10):
        s = math.sin(lat)
        n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * s * s)
        h = p * math.cos(lat) + z_m * s - WGS84_A_M * math.sqrt(1.0 - WGS84_E2 * s * s)
        new = math.atan2(z_m, p * (1.0 - WGS84_E2 * n / (n + h)))
        done = abs(new - lat) < 1e-15
        lat = new
        if done:
            break
    s = math.sin(lat)
    h = p * math.cos(lat) + z_m * s - WGS84_A_M * math.sqrt(1.0 - WGS84_E2 * s * s)
    return math.degrees(lat), math.degrees(lon), h


@dataclass(frozen=True)
class GeodeticOrigin:
    """Origin of W: latitude and longitude in degrees, height above the WGS-84 ellipsoid in m."""

    lat_deg: float
    lon_deg: float
    h_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and -90.0 < self.lat_deg < 90.0):
            raise ConfigError(f"origin latitude {self.lat_deg!r} deg: must be within (-90, 90)")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ConfigError(f"origin longitude {self.lon_deg!r} deg: must be within [-180, 180]")
        if not (math.isfinite(self.h_m) and -500.0 <= self.h_m <= 9000.0):
            raise ConfigError(f"origin height {self.h_m!r} m: must be within [-500, 9000]")


@dataclass(frozen=True)
class LocalTangentPlane:
    """ENU tangent plane about ``origin``: geodetic ⇄ W (x east, y north, z up), metres."""

    origin: GeodeticOrigin
    _ecef0: Vec3 = field(init=False, repr=False)
    _rot: tuple[float, float, float, float, float, float, float, float, float] = field(
        init=False, repr=False
    )

    def __post_init__(self) -> None:
        o = self.origin
        object.__setattr__(self, "_ecef0", geodetic_to_ecef(o.lat_deg, o.lon_deg, o.h_m))
        lat, lon = math.radians(o.lat_deg), math.radians(o.lon_deg)
        sl, cl = math.sin(lat), math.cos(lat)
        so, co = math.sin(lon), math.cos(lon)
        # Rows: east, north, up unit vectors in ECEF.
        rot = (-so, co, 0.0, -sl * co, -sl * so, cl, cl * co, cl * so, sl)
        object.__setattr__(self, "_rot", rot)

    def to_local(self, lat_deg: float, lon_deg: float, h_m: float) -> Vec3:
        """Position in W (m) of a geodetic point (ellipsoidal height)."""
        x, y, z = geodetic_to_ecef(lat_deg, lon_deg, h_m)
        x0, y0, z0 = self._ecef0
        dx, dy, dz = x - x0, y - y0, z - z0
        r = self._rot
        return (
            r[0] * dx + r[1] * dy + r[2] * dz,
            r[3] * dx + r[4] * dy + r[5] * dz,
            r[6] * dx + r[7] * dy + r[8] * dz,
        )

    def to_geodetic(self, p_W_m: Vec3) -> tuple[float, float, float]:
        """``(lat_deg, lon_deg, h_m)`` of a point given in W."""
        e, n, u = p_W_m
        r = self._rot
        x0, y0, z0 = self._ecef0
        # The rotation is orthonormal: ECEF = Rᵀ·ENU.
        x = x0 + r[0] * e + r[3] * n + r[6] * u
        y = y0 + r[1] * e + r[4] * n + r[7] * u
        z = z0 + r[2] * e + r[5] * n + r[8] * u
        return ecef_to_geodetic(x, y, z)
