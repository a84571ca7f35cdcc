"""WGS-84 geodesy against closed forms, and round trips."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.mavlink.geodesy import (
    WGS84_A_M,
    WGS84_B_M,
    WGS84_E2,
    GeodeticOrigin,
    LocalTangentPlane,
    ecef_to_geodetic,
    geodetic_to_ecef,
)
from hilmsg.errors import ConfigError

lat = st.floats(-89.9, 89.9)
lon = st.floats(-180.0, 180.0)
height = st.floats(-500.0, 20_000.0)


def test_ecef_of_reference_points():
    assert geodetic_to_ecef(0.0, 0.0, 0.0) == pytest.approx((WGS84_A_M, 0.0, 0.0), abs=1e-6)
    assert geodetic_to_ecef(0.0, 90.0, 100.0) == pytest.approx(
        (0.0, WGS84_A_M + 100, 0.0), abs=1e-6
    )
    assert geodetic_to_ecef(90.0, 0.0, 0.0) == pytest.approx((0.0, 0.0, WGS84_B_M), abs=1e-6)
    # b = a·sqrt(1 − e²): the flattening constants agree.
    assert pytest.approx(WGS84_A_M * math.sqrt(1 - WGS84_E2), rel=1e-15) == WGS84_B_M


def test_ecef_to_geodetic_at_the_poles_and_centre_plane():
    assert ecef_to_geodetic(0.0, 0.0, WGS84_B_M + 10.0) == pytest.approx(
        (90.0, 0.0, 10.0), abs=1e-6
    )
    lat_deg, lon_deg, h = ecef_to_geodetic(-WGS84_A_M - 5.0, 0.0, 0.0)
    assert (lat_deg, abs(lon_deg), h) == pytest.approx((0.0, 180.0, 5.0), abs=1e-6)


@given(lat, lon, height)
def test_geodetic_ecef_round_trip(la, lo, h):
    back = ecef_to_geodetic(*geodetic_to_ecef(la, lo, h))
    assert back[0] == pytest.approx(la, abs=1e-9)
    assert math.cos(math.radians(back[1] - lo)) == pytest.approx(1.0, abs=1e-15)
    assert back[2] == pytest.approx(h, abs=1e-6)


def test_small_displacements_follow_the_radii_of_curvature():
    """At height h, 1e-5 deg of latitude is (M + h)·dφ and of longitude (N + h)·cos φ·dλ."""
    phi = 47.397742
    ltp = LocalTangentPlane(GeodeticOrigin(phi, 8.545594, 488.0))
    s2 = math.sin(math.radians(phi)) ** 2
    M = WGS84_A_M * (1 - WGS84_E2) / (1 - WGS84_E2 * s2) ** 1.5
    N = WGS84_A_M / math.sqrt(1 - WGS84_E2 * s2)
    d = 1e-5
    east, north, _ = ltp.to_local(phi + d, 8.545594, 488.0)
    assert north == pytest.approx((M + 488.0) * math.radians(d), rel=1e-6)
    assert abs(east) < 1e-6
    east, north, _ = ltp.to_local(phi, 8.545594 + d, 488.0)
    assert east == pytest.approx(
        (N + 488.0) * math.cos(math.radians(phi)) * math.radians(d), rel=1e-6
    )
    assert ltp.to_local(phi, 8.545594, 498.0) == pytest.approx((0.0, 0.0, 10.0), abs=1e-6)


@given(
    st.floats(-60.0, 60.0),
    lon,
    st.tuples(st.floats(-5e3, 5e3), st.floats(-5e3, 5e3), st.floats(-100.0, 2e3)),
)
def test_local_tangent_plane_round_trip(la, lo, p):
    ltp = LocalTangentPlane(GeodeticOrigin(la, lo, 100.0))
    back = ltp.to_local(*ltp.to_geodetic(p))
    assert back == pytest.approx(p, abs=1e-6)


@pytest.mark.parametrize(
    ("la", "lo", "h"), [(90.0, 0.0, 0.0), (0.0, 181.0, 0.0), (0.0, 0.0, 1e5), (math.nan, 0, 0)]
)
def test_origin_refuses_nonsense(la, lo, h):
    with pytest.raises(ConfigError):
        GeodeticOrigin(la, lo, h)
