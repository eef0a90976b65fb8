"""The local frame against independent geodesy: pyproj's geodesic (Karney) and the ellipsoid's radii."""

import math

import numpy as np
import pytest
from pyproj import Geod

from asvops.errors import InputError
from asvops.geo import LocalFrame

WGS84 = Geod(ellps="WGS84")
rng = np.random.default_rng(3)


def test_small_offsets_match_the_radii_of_curvature():
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    for lat0, lon0 in [(38.9921135, -76.45382535), (-45.0, 170.0), (0.0, 0.0), (69.6, 18.9)]:
        frame = LocalFrame(lat0, lon0)
        phi = math.radians(lat0)
        M = a * (1 - e2) / (1 - e2 * math.sin(phi) ** 2) ** 1.5  # meridian radius
        N = a / math.sqrt(1 - e2 * math.sin(phi) ** 2)  # prime vertical radius
        dlat, dlon = 1e-6, 1e-6
        n, _ = frame.to_ned(lat0 + dlat, lon0)
        _, e = frame.to_ned(lat0, lon0 + dlon)
        assert float(n) == pytest.approx(math.radians(dlat) * M, rel=1e-6)
        assert float(e) == pytest.approx(math.radians(dlon) * N * math.cos(phi), rel=1e-6)


def test_distances_and_bearings_match_the_geodesic_within_a_kilometre():
    frame = LocalFrame(38.9921135, -76.45382535)
    for _ in range(200):
        az, dist = rng.uniform(-180, 180), rng.uniform(1, 1000)
        lon, lat, _ = WGS84.fwd(frame.lon0, frame.lat0, az, dist)
        n, e = frame.to_ned(lat, lon)
        assert math.hypot(n, e) == pytest.approx(dist, abs=1e-4 + 1e-7 * dist)
        assert math.degrees(math.atan2(e, n)) == pytest.approx(az, abs=1e-5) or abs(abs(az) - 180) < 1e-3


def test_round_trip_and_vectorised():
    frame = LocalFrame(-33.86, 151.21)
    n, e = rng.uniform(-500, 500, 50), rng.uniform(-500, 500, 50)
    lat, lon = frame.to_latlon(n, e)
    n2, e2 = frame.to_ned(lat, lon)
    assert np.allclose(n2, n, atol=1e-6) and np.allclose(e2, e, atol=1e-6)


def test_magnetic_frame_rotates_by_the_declination():
    true = LocalFrame(38.99, -76.45)
    mag = LocalFrame(38.99, -76.45, north="magnetic", declination_deg=-11.0)
    # a point due (magnetic) north: bearing −11° true
    lon, lat, _ = WGS84.fwd(-76.45, 38.99, -11.0, 100.0)
    n, e = mag.to_ned(lat, lon)
    assert (float(n), float(e)) == pytest.approx((100.0, 0.0), abs=1e-3)
    n_t, e_t = true.to_ned(lat, lon)
    assert math.hypot(n_t, e_t) == pytest.approx(100.0, abs=1e-3)
    # headings: a magnetic compass reading of 0 is −11° true, i.e. 0 in the magnetic frame
    assert mag.heading(0.0, "magnetic") == pytest.approx(0.0, abs=1e-12)
    assert LocalFrame(0, 0, declination_deg=-11.0).heading(0.0, "magnetic") == pytest.approx(math.radians(-11.0))
    assert mag.heading(349.0, "true") == pytest.approx(0.0, abs=1e-12)
    assert -math.pi <= true.heading(359.0, "true") <= math.pi


def test_bad_origin():
    with pytest.raises(InputError):
        LocalFrame(91.0, 0.0)
    with pytest.raises(InputError):
        LocalFrame(0.0, 0.0, north="grid")
    with pytest.raises(InputError):
        LocalFrame(0.0, 0.0).heading(10.0, "compass")


def test_one_fix_converts_to_the_same_bits_as_an_array_of_them():
    # the loop converts fixes one at a time (pyproj's scalar path); the vectorised path is the reference
    rng = np.random.default_rng(7)
    for north in ("true", "magnetic"):
        frame = LocalFrame(38.98, -76.48, north, -10.9)
        lat = 38.98 + rng.uniform(-0.05, 0.05, 200)
        lon = -76.48 + rng.uniform(-0.05, 0.05, 200)
        n_all, e_all = frame.to_ned(lat, lon)
        for i in range(200):
            n, e = frame.to_ned(float(lat[i]), float(lon[i]))
            assert isinstance(n, np.float64) and (n, e) == (n_all[i], e_all[i])
            lat_i, lon_i = frame.to_latlon(float(n_all[i]), float(e_all[i]))
            lat_a, lon_a = frame.to_latlon(n_all[i:i + 1], e_all[i:i + 1])
            assert (lat_i, lon_i) == (lat_a[0], lon_a[0])
    with pytest.raises(InputError, match="cannot convert"):
        frame.to_ned(math.nan, -76.48)
