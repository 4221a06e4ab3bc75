"""Geodetic <-> NED against the exact WGS-84 ECEF tangent plane, and the mission frame."""

import numpy as np
import pytest

from swarm_mav.errors import LinkError
from swarm_mav.link.frames import (
    Geodetic,
    MissionFrame,
    ecef_to_enu,
    geodetic_to_ecef,
    geodetic_to_ned,
    ned_to_geodetic,
)

CMAC = Geodetic(-35.363261, 149.165230, 584.0)


@pytest.mark.parametrize("dist_m,tol_m", [(1_000.0, 1e-6), (10_000.0, 1e-6)])
@pytest.mark.parametrize("origin", [CMAC, Geodetic(47.397742, 8.545594, 488.0), Geodetic(64.0, -21.9, 10.0)])
def test_ned_matches_exact_tangent_plane_horizontally(origin, dist_m, tol_m):
    rng = np.random.default_rng(0)
    ang = rng.uniform(0, 2 * np.pi, 200)
    ned = np.column_stack([dist_m * np.cos(ang), dist_m * np.sin(ang), np.zeros(200)])
    lat, lon, alt = ned_to_geodetic(ned, origin)
    enu = ecef_to_enu(geodetic_to_ecef(lat, lon, alt), origin)
    # exact north/east of those geodetic points, compared horizontally
    err = np.hypot(enu[:, 1] - ned[:, 0], enu[:, 0] - ned[:, 1])
    assert err.max() < tol_m
    np.testing.assert_allclose(alt, origin.alt_m)
    # independent check of scale: 1 km north is 1/M(lat) radians of latitude (M+h radius)
    lat1, _, _ = ned_to_geodetic(np.array([1000.0, 0.0, 0.0]), origin)
    phi = np.radians(origin.lat_deg)
    e2 = 6.69437999014e-3
    m = 6378137.0 * (1 - e2) / (1 - e2 * np.sin(phi) ** 2) ** 1.5
    assert np.radians(lat1 - origin.lat_deg) * (m + origin.alt_m) == pytest.approx(1000.0, rel=1e-6)


def test_round_trip_and_altitude_sign():
    ned = np.array([[10.0, -20.0, -5.0], [0.0, 0.0, 0.0], [-300.0, 123.0, 2.0]])
    lat, lon, alt = ned_to_geodetic(ned, CMAC)
    np.testing.assert_allclose(geodetic_to_ned(lat, lon, alt, CMAC), ned, atol=1e-7)
    assert alt[0] == pytest.approx(589.0)  # up is -z


def test_mission_frame_places_vehicles_with_own_origins():
    mf = MissionFrame(CMAC)
    # three vehicles whose EKF origins are 10 m apart east; each reports (0, 0, -5) locally
    for k, sid in enumerate((1, 2, 3)):
        lat, lon, alt = ned_to_geodetic(np.array([0.0, 10.0 * k, 0.0]), CMAC)
        assert mf.set_vehicle_origin(sid, Geodetic(float(lat), float(lon), float(alt)))
    local = np.tile([0.0, 0.0, -5.0], (3, 1))
    mission = mf.to_mission([1, 2, 3], local)
    np.testing.assert_allclose(mission, [[0, 0, -5], [0, 10, -5], [0, 20, -5]], atol=1e-6)
    np.testing.assert_allclose(mf.to_vehicle([3, 1], mission[[2, 0]]), local[:2], atol=1e-9)


def test_origin_sources_priority_and_home_offset():
    mf = MissionFrame(CMAC)
    home = Geodetic(*[float(v) for v in ned_to_geodetic(np.array([5.0, 0.0, 0.0]), CMAC)])
    # home is 5 m north of the mission origin and at local (2, 0, 0): the EKF origin is 3 m north
    assert mf.set_vehicle_origin_from_home(4, home, [2.0, 0.0, 0.0])
    np.testing.assert_allclose(mf.offsets([4]), [[3.0, 0.0, 0.0]], atol=1e-6)
    assert not mf.set_vehicle_origin_from_fix(4, CMAC, [0, 0, 0])  # worse source ignored
    assert mf.set_vehicle_origin(4, CMAC)  # GPS_GLOBAL_ORIGIN wins
    assert mf.origin_source(4) == "gps_global_origin"
    np.testing.assert_allclose(mf.offsets([4]), [[0.0, 0.0, 0.0]], atol=1e-9)
    with pytest.raises(LinkError, match=r"sysid \[9\]"):
        mf.offsets([4, 9])
    with pytest.raises(LinkError, match="invalid geodetic"):
        Geodetic(91.0, 0.0, 0.0)


def test_sphere_model_recovers_a_flat_earth_simulators_homes_exactly():
    # homes placed like sitl_mock/config.py does: lat0 + deg(n / R), lon0 + deg(e / (R cos lat0))
    R = 6378137.0
    homes = np.array([[0.0, 0.0], [0.0, 5.0], [5.0, 5.0], [-40.0, 12.5]])
    lat = CMAC.lat_deg + np.degrees(homes[:, 0] / R)
    lon = CMAC.lon_deg + np.degrees(homes[:, 1] / (R * np.cos(np.radians(CMAC.lat_deg))))
    sphere, exact = MissionFrame(CMAC, earth="sphere", radius_m=R), MissionFrame(CMAC)
    for k in range(4):
        sphere.set_vehicle_origin(k + 1, Geodetic(float(lat[k]), float(lon[k]), CMAC.alt_m))
        exact.set_vehicle_origin(k + 1, Geodetic(float(lat[k]), float(lon[k]), CMAC.alt_m))
    np.testing.assert_allclose(sphere.offsets([1, 2, 3, 4])[:, :2], homes, atol=1e-9)
    # the WGS-84 reading of the same homes is off by ~0.3 %: that is why the option exists
    err = np.abs(exact.offsets([1, 2, 3, 4])[:, :2] - homes).max()
    assert 1e-3 < err < 0.2
