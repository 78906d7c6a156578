"""WGS84 -> local ENU against closed forms and pyproj's geodesic."""

import numpy as np
import pytest
from pyproj import Geod

from gtrac_id.geo import LocalFrame, geodetic_to_enu


def test_enu_distance_and_azimuth_match_the_geodesic():
    frame = LocalFrame(47.47, 11.99, 0.0)
    geod = Geod(ellps="WGS84")
    az = np.array([0.0, 37.0, 90.0, 200.0, 315.0])
    dist = np.array([10.0, 250.0, 1000.0, 2500.0, 3000.0])
    lon, lat, _ = geod.fwd(np.full(5, 11.99), np.full(5, 47.47), az, dist)
    e, n, u = frame.to_enu(lat, lon, 0.0)
    # The ENU chord differs from the geodesic by d^3/(24 R^2) plus the drop below the
    # tangent plane; both are under a millimetre at 3 km.
    horiz = np.hypot(e, n)
    chord = np.sqrt(horiz**2 + u**2)
    assert np.allclose(chord, dist, atol=2e-3)
    daz = (np.degrees(np.arctan2(e, n)) - az + 180.0) % 360.0 - 180.0
    assert np.abs(daz).max() < 1e-5
    # Drop below the tangent plane ~ d^2 / (2 R)
    assert np.allclose(u, -(dist**2) / (2 * 6.371e6), rtol=0.01, atol=1e-4)


def test_roundtrip_and_reference_is_first_valid_fix():
    frame = LocalFrame(48.0, 9.0, 300.0)
    lat, lon, h = frame.to_geodetic(np.array([1200.0, -5.0]), np.array([-800.0, 3.0]), 0.0)
    e, n, u = frame.to_enu(lat, lon, h)
    assert e == pytest.approx([1200.0, -5.0], abs=1e-6)
    assert n == pytest.approx([-800.0, 3.0], abs=1e-6)
    x, y, f = geodetic_to_enu(np.array([np.nan, 48.0, 48.001]), np.array([np.nan, 9.0, 9.0]))
    assert np.isnan(x[0]) and x[1] == 0.0 and y[1] == 0.0
    assert y[2] == pytest.approx(111.2, abs=0.2)  # a milli-degree of latitude at 48 N
    assert f.lat0_deg == 48.0


def test_closed_form_ecef_equals_pyproj():
    from pyproj import Transformer

    from gtrac_id.geo import _ecef

    rng = np.random.default_rng(1)
    lat = rng.uniform(-89.9, 89.9, 2000)
    lon = rng.uniform(-180, 180, 2000)
    h = rng.uniform(-100, 5000, 2000)
    x, y, z = Transformer.from_crs("EPSG:4979", "EPSG:4978").transform(lat, lon, h)
    assert np.abs(_ecef(lat, lon, h) - np.stack([x, y, z], axis=-1)).max() < 1e-6


# --- closed forms -------------------------------------------------------------------------

A_M = 6378137.0
E2 = (1.0 / 298.257223563) * (2.0 - 1.0 / 298.257223563)


def test_points_on_the_reference_parallel_match_the_closed_form():
    # On the parallel through the reference, at the reference height h, ECEF points lie on
    # a circle of radius (N + h) cos(phi) about the polar axis: east, north and up are
    # (N+h) cos(phi) * (sin dl, sin(phi) (1 - cos dl), -cos(phi) (1 - cos dl)), exactly.
    for lat0, h in ((47.47, 520.0), (-33.9, 0.0), (71.0, 1500.0)):
        frame = LocalFrame(lat0, 11.99, h)
        dl = np.radians(np.array([-0.05, -0.001, 0.0, 0.002, 0.04]))
        e, n, u = frame.to_enu(np.full(dl.size, lat0), 11.99 + np.degrees(dl), h)
        phi = np.radians(lat0)
        rho = (A_M / np.sqrt(1 - E2 * np.sin(phi) ** 2) + h) * np.cos(phi)
        assert np.allclose(e, rho * np.sin(dl), atol=1e-6, rtol=0)
        assert np.allclose(n, rho * np.sin(phi) * (1 - np.cos(dl)), atol=1e-6, rtol=0)
        assert np.allclose(u, -rho * np.cos(phi) * (1 - np.cos(dl)), atol=1e-6, rtol=0)
    # straight above the reference is straight up
    e, n, u = LocalFrame(47.47, 11.99, 520.0).to_enu(np.array([47.47]), np.array([11.99]), np.array([620.0]))
    assert abs(e[0]) < 1e-7 and abs(n[0]) < 1e-7 and u[0] == pytest.approx(100.0, abs=1e-7)


def test_distances_between_track_points_match_the_geodesic_to_a_millimetre():
    # Any two points of a 5 km field, not just from the reference: the ENU chord is the
    # geodesic minus s^3 / (24 R^2) (0.13 mm at 5 km).
    geod = Geod(ellps="WGS84")
    rng = np.random.default_rng(7)
    lon0, lat0 = 11.99, 47.47
    lon, lat, _ = geod.fwd(np.full(200, lon0), np.full(200, lat0), rng.uniform(0, 360, 200), rng.uniform(0, 2500, 200))
    frame = LocalFrame(lat0, lon0, 0.0)
    e, n, u = frame.to_enu(lat, lon, 0.0)
    i, j = rng.integers(0, 200, 300), rng.integers(0, 200, 300)
    _, _, s = geod.inv(lon[i], lat[i], lon[j], lat[j])
    chord = np.sqrt((e[i] - e[j]) ** 2 + (n[i] - n[j]) ** 2 + (u[i] - u[j]) ** 2)
    assert s.max() > 4000.0
    assert np.abs(chord - s).max() < 1e-3
    # Horizontal ENU distances (what the turn radius uses) are the geodesic to a millimetre
    # within a kilometre of the reference.
    near = np.hypot(e, n) < 1000.0
    k = near[i] & near[j]
    horiz = np.hypot(e[i] - e[j], n[i] - n[j])
    assert k.sum() > 20 and np.abs(horiz[k] - s[k]).max() < 1e-3


def test_height_is_taken_into_account():
    # 500 m up, horizontal distances grow by (N + h) / N: 0.4 mm on 5 m, 0.8 m on 10 km.
    lat = np.array([47.47, 47.47])
    lon = np.array([11.99, 12.0])
    x0, _, f0 = geodetic_to_enu(lat, lon)
    x5, _, f5 = geodetic_to_enu(lat, lon, height_m=500.0)
    assert f0.height0_m == 0.0 and f5.height0_m == 500.0
    rho0 = A_M / np.sqrt(1 - E2 * np.sin(np.radians(47.47)) ** 2) * np.cos(np.radians(47.47))
    assert x0[1] == pytest.approx(rho0 * np.sin(np.radians(0.01)), abs=1e-6)
    assert x5[1] / x0[1] == pytest.approx((rho0 + 500.0 * np.cos(np.radians(47.47))) / rho0, rel=1e-12)


def test_a_reference_point_the_user_gives():
    from gtrac_id.geo import parse_origin
    from gtrac_id.errors import UsageError

    assert parse_origin("47.47, 11.99") == LocalFrame(47.47, 11.99, 0.0)
    assert parse_origin("47.47,11.99,520") == LocalFrame(47.47, 11.99, 520.0)
    frame = parse_origin("48.0,9.0")
    x, y, f = geodetic_to_enu(np.array([48.0, 48.001]), np.array([9.0, 9.0]), frame)
    assert f is frame and x[0] == 0.0 and y[1] == pytest.approx(111.2, abs=0.2)
    for bad in ("47.47", "north,east", "47,11,5,6", "95,11", "47,nan"):
        with pytest.raises(UsageError, match="origin"):
            parse_origin(bad)


def test_preferred_fixes_keep_the_best_message_of_each_epoch():
    from gtrac_id.geo import preferred_fixes

    # one second of a receiver: 129025 at 10 Hz, 129029 and 65267 once, 9 and 4 ms later
    t = np.concatenate([0.0131 + 0.1 * np.arange(10), [0.0221], [0.0171]])
    pgn = np.array([129025] * 10 + [129029, 65267])
    keep = preferred_fixes(t, pgn)
    assert not keep[0] and keep[1:10].all()  # the rapid update of the 129029 epoch goes
    assert keep[10] and not keep[11]
    # without 129029, 65267 gives way to 129025; a lone 65267 stays
    assert list(preferred_fixes([0.0, 0.004, 5.0], [129025, 65267, 65267])) == [True, False, True]
    assert preferred_fixes(t, np.full(t.size, 129025)).all()


# --- the lever arm ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "heading, expected",
    [
        # antenna 1.5 m ahead and 0.5 m left of the rear-axle centre, seen at (10, 20):
        # the rear axle is 1.5 m behind along the heading and 0.5 m to the right of it.
        (0.0, (10.5, 18.5)),  # north: behind is south, right is east
        (90.0, (8.5, 19.5)),  # east: behind is west, right is south
        (180.0, (9.5, 21.5)),  # south: behind is north, right is west
        (270.0, (11.5, 20.5)),  # west: behind is east, right is north
        # 30 deg: forward (1/2, r3/2), left (-r3/2, 1/2); 10 - 0.75 + 0.25 r3, 20 - 0.75 r3 - 0.25
        (30.0, (9.25 + 0.25 * 3**0.5, 19.75 - 0.75 * 3**0.5)),
        # 120: forward (r3/2, -1/2), left (1/2, r3/2)
        (120.0, (9.75 - 0.75 * 3**0.5, 20.75 - 0.25 * 3**0.5)),
        # 210: forward (-1/2, -r3/2), left (r3/2, -1/2)
        (210.0, (10.75 - 0.25 * 3**0.5, 20.25 + 0.75 * 3**0.5)),
        # 300: forward (-r3/2, 1/2), left (-1/2, -r3/2)
        (300.0, (10.25 + 0.75 * 3**0.5, 19.25 + 0.25 * 3**0.5)),
    ],
)
def test_lever_arm_by_hand_in_every_quadrant(heading, expected):
    from gtrac_id.geo import antenna_to_rear_axle

    x, y = antenna_to_rear_axle(np.array([10.0]), np.array([20.0]), np.array([heading]), 1.5, 0.5)
    assert (x[0], y[0]) == pytest.approx(expected, abs=1e-12)
    # heading wraps: -60 is 300
    x2, y2 = antenna_to_rear_axle(np.array([10.0]), np.array([20.0]), np.array([heading - 360.0]), 1.5, 0.5)
    assert (x2[0], y2[0]) == pytest.approx(expected, abs=1e-9)


def _kasa_radius(x, y):
    a = np.column_stack([x, y, np.ones(x.size)])
    cx, cy, c = np.linalg.lstsq(a, x * x + y * y, rcond=None)[0]
    return float(np.sqrt(c + cx * cx / 4 + cy * cy / 4))


def test_rear_axle_path_of_a_simulated_turn_has_the_model_radius(tmp_path):
    from gtrac_id.analysis.estimate import unwrap_heading
    from gtrac_id.geo import POSITION_PGNS, antenna_to_rear_axle, preferred_fixes
    from gtrac_id.can.dbc import load_database
    from gtrac_id.bus.encode_channels import ChannelNoise, encode_run
    from gtrac_id.can.io import write_log
    from gtrac_id.decoding.pipeline import decode
    from gtrac_id.model import Params, simulate
    from gtrac_id.model.scenarios import Scenario, Setpoints, commands, hold, ramp
    from gtrac_id.model.integrate import limit_acceleration
    from gtrac_id.sim.logs import DEFAULT_ORIGIN, scenario_run

    params = Params(antenna_x_m=1.8, antenna_y_m=0.4)
    sc = Scenario("t", "test", "turn", Setpoints(20.0, -6.0, 1.5), 40.0, (
        hold("max_accel_mps2", 0.0, 40.0, 0.5), hold("speed_cmd_mps", 0.0, 1.0, 0.0),
        ramp("speed_cmd_mps", 1.0, 4.0, 1.5, from_=0.0), hold("speed_cmd_mps", 4.0, 40.0, 1.5),
        hold("front_axle_angle_cmd_deg", 0.0, 5.0, 0.0), hold("front_axle_angle_cmd_deg", 5.0, 40.0, 20.0),
        hold("rear_axle_angle_cmd_deg", 0.0, 5.0, 0.0), hold("rear_axle_angle_cmd_deg", 5.0, 40.0, -6.0),
    ))
    cmd = commands(sc)
    speed = limit_acceleration(cmd["time_s"], cmd["speed_cmd_mps"], cmd["max_accel_mps2"])
    u = np.column_stack([cmd["front_axle_angle_cmd_deg"], cmd["rear_axle_angle_cmd_deg"], speed])
    sim = simulate("dynamic-linear", params, cmd["time_s"], u)
    run = scenario_run(sim, cmd, params)
    start = 1_781_000_000.0
    frames = encode_run(load_database(), run, start_s=start, noise=ChannelNoise(), seed=5, origin=DEFAULT_ORIGIN)
    write_log(tmp_path / "turn.log", [frames])
    table, _ = decode(tmp_path / "turn.log")  # the default frame: the first fix

    pos = table[table["pgn"].isin(POSITION_PGNS)]
    pos = pos[preferred_fixes(pos["time_s"], pos["pgn"])]
    hd = table[np.isfinite(table["heading_deg"])]
    # the heading at each fix (127250 comes 2 ms after 129025), unwrapped to interpolate
    heading = np.interp(pos["time_s"], hd["time_s"], unwrap_heading(hd["time_s"].to_numpy(), hd["heading_deg"].to_numpy()))
    xr, yr = antenna_to_rear_axle(pos["x_m"], pos["y_m"], heading, params.antenna_x_m, params.antenna_y_m)
    w = (pos["time_s"].to_numpy() - start > 12.0) & (pos["time_s"].to_numpy() - start < 38.0)
    ws = (sim["t"] > 12.0) & (sim["t"] < 38.0)
    r_model = _kasa_radius(sim["x_m"][ws], sim["y_m"][ws])  # the model's rear-axle centre
    r_rear = _kasa_radius(xr[w], yr[w])
    r_antenna = _kasa_radius(pos["x_m"].to_numpy()[w], pos["y_m"].to_numpy()[w])
    assert 4.0 < r_model < 8.0
    assert abs(r_antenna - r_model) > 0.2  # the lever arm matters ...
    assert r_rear == pytest.approx(r_model, abs=2e-3)  # ... and is removed
