"""Kalman/RTS smoothing of position, heading, yaw rate, speed and sideslip against simulated truth.

Every log here is simulated by the built-in model (gtrac_id.sim.logs) with the
simulator's sensor noise (ChannelNoise: 1 cm GNSS, 0.05 deg heading, 0.2 deg course,
0.01 m/s SOG, 0.05 deg/s yaw rate) and decoded like a user's log; the truth is the
model's own trajectory at 1 ms.  The bounds are a fraction of the raw sensor error,
measured in the same test on the same samples, and the reported 1-sigma stds must
describe the errors (their normalised RMS near 1).
"""

from __future__ import annotations

import numpy as np
import pytest

from gtrac_id.analysis.estimate import EstimatorSettings, OUTPUT_COLUMNS, smooth_run, unwrap_heading
from gtrac_id.errors import UsageError

START_S = 1_781_000_000.0
GNSS_PGNS = (129025, 129026, 127250, 129029, 65267)


def _wrap(d):
    return (np.asarray(d) + 180.0) % 360.0 - 180.0


def _scenario(name, front, rear, speed, duration, accel=0.5, t_steer=5.0):
    from gtrac_id.model.scenarios import Scenario, Setpoints, hold, ramp

    segs = [
        hold("max_accel_mps2", 0.0, duration, accel),
        hold("speed_cmd_mps", 0.0, 1.0, 0.0),
        hold("front_axle_angle_cmd_deg", 0.0, t_steer, 0.0),
        hold("front_axle_angle_cmd_deg", t_steer, duration, front),
        hold("rear_axle_angle_cmd_deg", 0.0, t_steer, 0.0),
        hold("rear_axle_angle_cmd_deg", t_steer, duration, rear),
    ]
    if accel is None:  # a full-throttle step
        segs.append(hold("speed_cmd_mps", 1.0, duration, speed))
    else:
        segs += [ramp("speed_cmd_mps", 1.0, 4.0, speed, from_=0.0), hold("speed_cmd_mps", 4.0, duration, speed)]
    return Scenario(name, "test", "other", Setpoints(front, rear, speed), duration, tuple(segs))


def _simulate(path, scenario, seed, params=None):
    """(truth run at 1 ms, decoded native-rate table) of a noisy simulated log."""
    from gtrac_id.can.dbc import load_database
    from gtrac_id.bus.encode_channels import ChannelNoise, encode_run
    from gtrac_id.can.io import write_log
    from gtrac_id.decoding.pipeline import DecodeOptions, decode
    from gtrac_id.model import Params
    from gtrac_id.sim.logs import DEFAULT_ORIGIN, simulate_scenario

    params = params or Params(antenna_x_m=1.6, antenna_y_m=0.3)
    run = simulate_scenario(scenario, params)
    frames = encode_run(load_database(), run, start_s=START_S, noise=ChannelNoise(), seed=seed, origin=DEFAULT_ORIGIN)
    write_log(path, [frames])
    table, _ = decode(path, options=DecodeOptions(frame=DEFAULT_ORIGIN))
    return run, table


def _truth(run, t_abs, name):
    t = np.asarray(t_abs) - START_S
    if name == "sideslip_deg":
        return _wrap(_truth(run, t_abs, "heading_deg") - _truth(run, t_abs, "course_deg"))
    if name == "curvature_per_m":
        return _truth(run, t_abs, "yaw_rate_dps") * np.pi / 180.0 / np.maximum(_truth(run, t_abs, "sog_mps"), 1e-6)
    v = run[name]
    if name in ("heading_deg", "course_deg"):
        return np.mod(np.interp(t, run["time_s"], np.unwrap(v, period=360.0)), 360.0)
    return np.interp(t, run["time_s"], v)


def _err(run, t_abs, name, value):
    e = np.asarray(value, np.float64) - _truth(run, t_abs, name)
    return _wrap(e) if name.endswith("_deg") else e


def _rms(x):
    x = np.asarray(x)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x)))


RAW = {  # smoothed channel -> (raw table channel, truth channel)
    "x_m": ("x_m", "x_m"),
    "y_m": ("y_m", "y_m"),
    "heading_deg": ("heading_deg", "heading_deg"),
    "course_deg": ("course_deg", "course_deg"),
    "speed_mps": ("sog_mps", "sog_mps"),
    "yaw_rate_dps": ("yaw_rate_dps", "yaw_rate_dps"),
}


@pytest.fixture(scope="module")
def turn(tmp_path_factory):
    """Coordinated 4WS turn 20/-6 at 1.5 m/s: about 1.5 circles of 5.6 m, heading through 0/360."""
    path = tmp_path_factory.mktemp("est") / "turn.log"
    run, table = _simulate(path, _scenario("turn", 20.0, -6.0, 1.5, 40.0), seed=11)
    return run, table, smooth_run(table)


@pytest.fixture(scope="module")
def crab(tmp_path_factory):
    path = tmp_path_factory.mktemp("est") / "crab.log"
    run, table = _simulate(path, _scenario("crab", 10.0, 10.0, 1.5, 25.0), seed=12)
    return run, table, smooth_run(table)


def test_output_columns_and_grid(turn):
    run, table, out = turn
    for name in OUTPUT_COLUMNS:
        assert name in out
        if name != "time_s":
            assert f"{name}_std" in out
    dt = np.diff(out["time_s"].to_numpy())
    assert np.allclose(dt, 0.05, atol=1e-6)
    # on multiples of the step in the log's time base, spanning the measurements
    assert np.allclose(np.round(out["time_s"] * 20) / 20, out["time_s"], atol=1e-6)
    assert out["time_s"].iloc[0] >= table["time_s"].min() - 1e-9
    assert out["time_s"].iloc[-1] <= table["time_s"].max() + 1e-9
    assert out["time_s"].iloc[-1] - out["time_s"].iloc[0] > 39.8
    h = out["heading_deg"].to_numpy()
    assert np.all((h >= 0) & (h < 360))
    c = out["course_deg"].dropna().to_numpy()
    assert np.all((c >= 0) & (c < 360))


@pytest.mark.parametrize(
    "name, bound",
    [("x_m", 0.004), ("y_m", 0.004), ("heading_deg", 0.015), ("course_deg", 0.15), ("speed_mps", 0.007), ("yaw_rate_dps", 0.025)],
)
def test_smoothed_errors_are_small_and_below_the_sensors(turn, name, bound):
    run, table, out = turn
    t = out["time_s"].to_numpy()
    moving = _truth(run, t, "sog_mps") > 0.3
    keep = moving if name == "course_deg" else np.ones(t.size, bool)
    raw_name, truth_name = RAW[name]
    err = _err(run, t[keep], truth_name, out[name].to_numpy()[keep])
    rows = table[np.isfinite(table[raw_name])]
    if name == "course_deg":
        rows = rows[_truth(run, rows["time_s"], "sog_mps") > 0.3]
    raw = _err(run, rows["time_s"].to_numpy(), truth_name, rows[raw_name].to_numpy())
    assert _rms(err) < bound
    assert _rms(err) < 0.6 * _rms(raw), (name, _rms(err), _rms(raw))
    # the 1-sigma stds describe the errors
    z = err / out[f"{name}_std"].to_numpy()[keep]
    assert 0.6 < _rms(z) < 1.6, (name, _rms(z))


def test_heading_wraps_through_north_without_a_jump(turn):
    run, table, out = turn
    t = out["time_s"].to_numpy()
    true_h = _truth(run, t, "heading_deg")
    crossings = np.flatnonzero(np.abs(np.diff(true_h)) > 180.0)
    assert crossings.size >= 1  # the test drives through north at least once
    h = out["heading_deg"].to_numpy()
    assert np.abs(_wrap(np.diff(h))).max() < 1.0  # never more than a step's turn (13 deg/s * 0.05 s)
    near = np.abs(_wrap(true_h)) < 5.0
    assert near.sum() > 5 and np.abs(_wrap(h[near] - true_h[near])).max() < 0.05


def test_curvature_is_the_inverse_radius_of_the_steady_circle(turn):
    run, table, out = turn
    t = out["time_s"].to_numpy()
    steady = (t - START_S > 12.0) & (t - START_S < 38.0)
    k = out["curvature_per_m"].to_numpy()[steady]
    true_k = _truth(run, t[steady], "curvature_per_m")
    assert _rms(k - true_k) < 1e-3  # 1/m, of 0.19: mostly the speed error (0.005 of 1.43 m/s)
    assert 0.6 < _rms((k - true_k) / out["curvature_per_m_std"].to_numpy()[steady]) < 1.6
    # the radius of the antenna's true path over the steady window (an algebraic circle fit)
    ts = (run["time_s"] > 12.0) & (run["time_s"] < 38.0)
    x, y = run["x_m"][ts], run["y_m"][ts]
    a = np.column_stack([x, y, np.ones(x.size)])
    cx, cy, c = np.linalg.lstsq(a, x * x + y * y, rcond=None)[0]
    radius = np.sqrt(c + cx * cx / 4 + cy * cy / 4)
    assert 1.0 / np.mean(k) == pytest.approx(radius, rel=1e-3)


def test_crab_sideslip_is_the_crab_angle(crab):
    run, table, out = crab
    t = out["time_s"].to_numpy()
    steady = (t - START_S > 11.0) & (t - START_S < 24.0)
    slip = out["sideslip_deg"].to_numpy()[steady]
    # Crab steering to the left (both axles at +10 deg) drives straight, 10 deg to the left
    # of the heading: a positive sideslip equal to the axle angle the model reached.
    axle = np.interp(t[steady] - START_S, run["time_s"], 0.5 * (run["front_axle_angle_deg"] + run["rear_axle_angle_deg"]))
    assert np.mean(axle) == pytest.approx(10.0, abs=0.3)
    assert np.mean(slip) == pytest.approx(np.mean(axle), abs=0.02)
    assert abs(np.mean(out["yaw_rate_dps"].to_numpy()[steady])) < 0.01
    err = _err(run, t[steady], "sideslip_deg", slip)
    rows = table[np.isfinite(table["heading_deg"])]
    # raw sideslip: each heading with the course of the same GNSS epoch
    cog = table[np.isfinite(table["course_deg"])]
    c = np.interp(rows["time_s"], cog["time_s"], np.unwrap(cog["course_deg"], period=360.0))
    raw = _wrap(rows["heading_deg"].to_numpy() - c - _truth(run, rows["time_s"], "sideslip_deg"))
    raw = raw[(rows["time_s"].to_numpy() - START_S > 11.0) & (rows["time_s"].to_numpy() - START_S < 24.0)]
    assert _rms(err) < 0.12 and _rms(err) < 0.6 * _rms(raw)
    assert 0.6 < _rms(err / out["sideslip_deg_std"].to_numpy()[steady]) < 1.6


def test_a_gnss_outage_is_bridged(turn):
    run, table, _ = turn
    t_rel = table["time_s"].to_numpy() - START_S
    gap = (t_rel > 20.0) & (t_rel < 24.0) & table["pgn"].isin(GNSS_PGNS).to_numpy()
    out = smooth_run(table[~gap])
    t = out["time_s"].to_numpy()
    inside = (t - START_S > 20.5) & (t - START_S < 23.5)
    outside = (t - START_S > 10.0) & (t - START_S < 19.0)
    for name, bound in (("x_m", 0.03), ("y_m", 0.03), ("course_deg", 1.0), ("speed_mps", 0.03), ("heading_deg", 0.03)):
        truth_name = RAW[name][1]
        e = _err(run, t, truth_name, out[name].to_numpy())
        std = out[f"{name}_std"].to_numpy()
        assert np.abs(e[inside]).max() < bound, (name, np.abs(e[inside]).max())
        assert np.all(np.abs(e[inside]) < 4.0 * std[inside]), name
        if name != "heading_deg":  # (the yaw rate carries the heading through the gap)
            # the uncertainty says there was a gap
            assert std[inside].max() > 5.0 * np.median(std[outside]), name


def test_a_yaw_rate_offset_is_estimated_and_removed(turn):
    run, table, _ = turn
    biased = table.copy()
    biased["yaw_rate_dps"] = biased["yaw_rate_dps"] + 0.4
    out = smooth_run(biased)
    t = out["time_s"].to_numpy()
    late = t - START_S > 10.0
    assert np.mean(out["yaw_rate_bias_dps"].to_numpy()[late]) == pytest.approx(0.4, abs=0.02)
    err = _err(run, t, "yaw_rate_dps", out["yaw_rate_dps"].to_numpy())
    assert _rms(err[late]) < 0.03


def test_speed_through_a_full_throttle_start(tmp_path):
    run, table = _simulate(tmp_path / "accel.log", _scenario("accel", 0.0, 0.0, 11.11, 20.0, accel=None), seed=13)
    out = smooth_run(table)
    t = out["time_s"].to_numpy()
    speed = out["speed_mps"].to_numpy()
    assert speed.max() > 8.0  # it accelerated
    err = speed - _truth(run, t, "sog_mps")
    rows = table[np.isfinite(table["sog_mps"])]
    raw = rows["sog_mps"].to_numpy() - _truth(run, rows["time_s"], "sog_mps")
    assert _rms(err) < 0.008 and _rms(err) < 0.8 * _rms(raw)
    # the along-track acceleration (up to 2.3 m/s^2 here) against the truth's d(sog)/dt
    accel = np.interp(t - START_S, run["time_s"], np.gradient(run["sog_mps"], run["time_s"]))
    assert accel.max() > 2.0 and _rms(out["accel_mps2"].to_numpy() - accel) < 0.06
    pos = np.hypot(*(out[c].to_numpy() - _truth(run, t, c) for c in ("x_m", "y_m")))
    assert _rms(pos) < 0.005  # 11 m/s: a 20 ms timing slip would be 0.2 m


def test_rear_axle_columns_with_the_lever_arm(turn):
    run, table, out = turn
    s = EstimatorSettings(antenna_x_m=1.6, antenna_y_m=0.3)
    rear = smooth_run(table, s)
    t = rear["time_s"].to_numpy()
    # the model's rear-axle centre: the antenna minus the lever arm turned by the true yaw
    yaw = np.radians(90.0 - _truth(run, t, "heading_deg"))
    xr = _truth(run, t, "x_m") - (np.cos(yaw) * 1.6 - np.sin(yaw) * 0.3)
    yr = _truth(run, t, "y_m") - (np.sin(yaw) * 1.6 + np.cos(yaw) * 0.3)
    assert _rms(rear["rear_axle_x_m"] - xr) < 0.004 and _rms(rear["rear_axle_y_m"] - yr) < 0.004
    assert "rear_axle_x_m" not in out


def test_rate_and_settings(turn):
    run, table, _ = turn
    out = smooth_run(table, rate_hz=10.0)
    assert np.allclose(np.diff(out["time_s"]), 0.1, atol=1e-6)
    assert _rms(_err(run, out["time_s"], "x_m", out["x_m"])) < 0.005
    with pytest.raises(UsageError, match="position_std_m"):
        smooth_run(table, EstimatorSettings(position_std_m=0.0))
    with pytest.raises(UsageError, match="no GNSS position"):
        smooth_run(table.assign(x_m=np.nan), path="some.log")
    with pytest.raises(UsageError, match="some.log"):
        smooth_run(table.assign(x_m=np.nan), path="some.log")


def test_unwrap_heading_bridges_a_long_gap_with_the_yaw_rate():
    # 20 deg/s to the left (compass heading falls), headings missing for 12 s: 240 deg,
    # more than half a turn, which np.unwrap would fold the wrong way.
    t = np.concatenate([np.arange(0, 5, 0.1), np.arange(17, 20, 0.1)])
    true = 100.0 - 20.0 * t
    tr = np.arange(0, 20, 0.02)
    got = unwrap_heading(t, np.mod(true, 360.0), tr, np.full(tr.size, 20.0))
    assert np.allclose(got, true, atol=1e-6)
    assert not np.allclose(np.unwrap(np.mod(true, 360.0), period=360.0), true)
    # without a yaw rate, the nearest way round
    assert np.allclose(unwrap_heading(t[:50], np.mod(true[:50], 360.0)), true[:50])
