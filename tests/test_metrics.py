"""Metrics against the truth of simulated logs (0.05 deg axle noise, 1 cm GNSS noise), the
circle fit against closed forms, and the real-vs-twin comparison."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gtrac_id.analysis.circle import CircleFitError, fit_circle, taubin_circle
from gtrac_id.analysis.comparison import compare_logs, difference_row, percent_difference
from gtrac_id.analysis.metrics import ENTRY_KEYS, log_metrics
from gtrac_id.analysis.stats import circular_stats, first_crossing, mean_stats
from gtrac_id.errors import UsageError
from metrics_sim import START_S, sim_log, true_crossing, true_mean

TRACK_M = 1.9


@pytest.fixture(scope="session")
def sim_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("metrics_sim")


def _radius_tol(r: float) -> float:
    return max(0.002 * r, 0.01)


def _wheel_path(log, mask, wx: float, wy: float) -> tuple[np.ndarray, np.ndarray]:
    """True path of a point of the vehicle (wx ahead of, wy left of the rear-axle centre)."""
    psi = np.radians(log.sim["heading_deg"][mask])
    x, y = log.sim["x_m"][mask], log.sim["y_m"][mask]
    return x + wx * np.sin(psi) - wy * np.cos(psi), y + wx * np.cos(psi) + wy * np.sin(psi)


@pytest.mark.parametrize("scenario, params", [("turn_35_-12", "default"), ("turn_15_-5", "real"), ("min_turn", "real")])
def test_turn_means_and_radii_match_the_truth(sim_dir, scenario, params):
    log = sim_log(sim_dir, scenario, params=params)
    e = log_metrics(log.path, params=log.params, track_m=TRACK_M)
    w = tuple(e["window_s"])
    for axle in ("front", "rear"):
        truth = true_mean(log, f"{axle}_axle_angle_deg", w)
        err = e[f"{axle}_axle_angle_mean_deg"] - truth
        assert abs(err) < 0.01
        assert abs(err) < 5 * e[f"{axle}_axle_angle_mean_deg_sem"]  # the uncertainty is honest
        assert e[f"{axle}_axle_angle_mean_deg_std"] == pytest.approx(0.05, rel=0.15)  # the sensor noise
        assert e[f"{axle}_axle_angle_cmd_deg"] == log.run[f"{axle}_axle_angle_cmd_deg"][log.window_run(w)][0]
    m = log.window_run(w)
    antenna = fit_circle(log.run["x_m"][m][::5], log.run["y_m"][m][::5])
    assert antenna.rms_residual_m < 1e-3  # the true path is a circle: steady state
    assert abs(e["turn_radius_m"] - antenna.radius_m) < _radius_tol(antenna.radius_m)
    assert abs(e["turn_radius_m"] - antenna.radius_m) < 5 * e["turn_radius_m_std"]
    rear = fit_circle(log.sim["x_m"][m][::5], log.sim["y_m"][m][::5])
    assert abs(e["rear_axle_turn_radius_m"] - rear.radius_m) < _radius_tol(rear.radius_m)
    # ISO 789-3: the diameter of the circle the outermost wheel's contact centre describes.
    wb = log.params.wheelbase_m
    wheels = [(0.0, TRACK_M / 2), (0.0, -TRACK_M / 2), (wb, TRACK_M / 2), (wb, -TRACK_M / 2)]
    diameter = max(2 * fit_circle(*_wheel_path(log, m, wx, wy)).radius_m for wx, wy in wheels)
    assert abs(e["turning_diameter_iso789_m"] - diameter) < 2 * _radius_tol(diameter / 2)
    assert e["crab_angle_deg"] is None


def test_crab_reports_the_crab_angle_and_no_radius(sim_dir):
    log = sim_log(sim_dir, "crab_8_8", params="real")
    e = log_metrics(log.path)
    assert e["test"] == "turn" and e["turn_radius_m"] is None and e["turn_radius_m_std"] is None
    m = log.window_run(tuple(e["window_s"]))
    truth = circular_stats(log.run["heading_deg"][m] - log.run["course_deg"][m]).mean
    assert truth > 7.0  # crabbing left: positive, like the axle angles (ISO 8855)
    assert abs(e["crab_angle_deg"] - truth) < 0.1
    for axle in ("front", "rear"):
        assert abs(e[f"{axle}_axle_angle_mean_deg"] - true_mean(log, f"{axle}_axle_angle_deg", tuple(e["window_s"]))) < 0.01


def test_acceleration_figures_match_the_truth(sim_dir):
    log = sim_log(sim_dir, "acceleration", params="real")
    e = log_metrics(log.path)
    t_step, t_drop = e["window_s"]
    t = log.run["time_s"] + log.start_s
    top_w = (t >= t_drop - 5.0) & (t <= t_drop)
    for speed, top_key, t90_key, tol in (("ground_speed_mps", "top_speed_mps", "time_to_90pct_top_speed_s", 0.03),
                                         ("wheel_speed_mps", "wheel_top_speed_mps", "wheel_time_to_90pct_top_speed_s", 0.03)):
        top = log.run[speed][top_w].mean()
        assert abs(e[top_key] - top) < tol
        t90 = true_crossing(t, log.run[speed], 0.9 * top, t_step) - t_step
        assert abs(e[t90_key] - t90) < 0.05
        assert abs(e[t90_key] - t90) < 5 * e[t90_key + "_std"] + 1e-3
    assert e["speed_source"] == "ground_speed_mps"
    eng = log.run["engine_speed_rpm"]
    final = eng[top_w].mean()
    assert abs(e["engine_speed_final_rpm"] - final) < 2.0
    assert abs(e["engine_speed_start_rpm"] - eng[(t >= t_step - 1) & (t < t_step)].mean()) < 2.0
    load = (t >= t_step) & (t <= t_drop)
    k0 = np.flatnonzero(eng[load] >= 0.95 * final)[0]
    te, ee = t[load][k0:], eng[load][k0:]
    k = int(np.argmin(ee))
    assert abs(e["engine_speed_min_rpm"] - ee[k]) < 5.0
    assert e["engine_speed_drop_rpm"] > 50.0  # the engine pulls down under load here
    assert abs(e["engine_speed_min_time_s"] - (te[k] - t_step)) < 0.1
    back = np.flatnonzero(ee[k:] >= 0.99 * final)[0]
    assert abs(e["engine_speed_recovery_s"] - (te[k + back] - te[k])) < 0.1
    g, wv = log.run["ground_speed_mps"][top_w].mean(), log.run["wheel_speed_mps"][top_w].mean()
    assert abs(e["wheel_slip_pct"] - 100 * (1 - g / wv)) < 0.05
    acc = (t >= t_step) & (t <= t_step + e["time_to_90pct_top_speed_s"]) & (log.run["wheel_speed_mps"] > 0.5)
    slip = 100 * (1 - log.run["ground_speed_mps"][acc] / log.run["wheel_speed_mps"][acc])
    assert abs(e["wheel_slip_max_pct"] - slip.max()) < 0.3
    for key in ENTRY_KEYS:  # the turn figures stay empty
        if key.startswith(("front_axle", "rear_axle", "turn_radius")):
            assert e[key] is None


def test_no_commands_is_other_with_empty_figures(sim_dir):
    log = sim_log(sim_dir, "turn_35_-12", commands=False)
    e = log_metrics(log.path)
    assert e["test"] == "other" and e["window_source"] == "log" and e["tests_found"] == 0
    figures = [k for k in ENTRY_KEYS if k not in ("log", "test", "name", "kind", "window_s", "window_source",
                                                 "span_s", "tests_found")]
    assert all(e[k] is None for k in figures)


def test_window_outside_the_log_is_one_line(sim_dir, tmp_path):
    log = sim_log(sim_dir, "turn_35_-12")
    man = tmp_path / "manifest.yaml"
    man.write_text(f"schema: gtrac-id/manifest/1\nlogs:\n- log: {log.path}\n  window_s: [20.0, 30.0]\n")
    with pytest.raises(UsageError, match=r"outside the log \(window_s is log time") as err:
        log_metrics(log.path, manifest=man)
    assert "\n" not in str(err.value) and str(man) in str(err.value)


# --- circle fit: closed forms ---------------------------------------------------------------


def test_circle_fit_recovers_a_known_circle_with_honest_uncertainty():
    rng = np.random.default_rng(5)
    errors, stds = [], []
    for _ in range(40):
        th = np.linspace(0.0, 4 * np.pi, 200, endpoint=False)
        x = 3512.0 + 4.0 * np.cos(th) + rng.normal(0, 0.01, th.size)
        y = -871.0 + 4.0 * np.sin(th) + rng.normal(0, 0.01, th.size)
        f = fit_circle(x, y)
        errors.append(f.radius_m - 4.0)
        stds.append(f.radius_std_m)
        assert f.center_x_m == pytest.approx(3512.0, abs=5e-3) and f.center_y_m == pytest.approx(-871.0, abs=5e-3)
    # Closed form: the radius' std for n points of noise s spread evenly is s / sqrt(n).
    assert np.mean(stds) == pytest.approx(0.01 / math.sqrt(200), rel=0.1)
    assert np.std(errors) == pytest.approx(np.mean(stds), rel=0.35)
    assert abs(np.mean(errors)) < 3 * np.mean(stds) / math.sqrt(40)


def test_taubin_is_exact_without_noise_and_the_geometric_fit_refines_an_arc():
    th = np.linspace(0.3, 0.9, 30)
    x, y = 2.0 + 7.5 * np.cos(th), -1.0 + 7.5 * np.sin(th)
    assert taubin_circle(x, y) == pytest.approx((2.0, -1.0, 7.5), abs=1e-9)
    assert fit_circle(x, y).radius_m == pytest.approx(7.5, abs=1e-9)


def test_circle_fit_rejects_lines_and_too_few_points():
    with pytest.raises(CircleFitError, match="straight line"):
        fit_circle(np.arange(10.0), 2.0 * np.arange(10.0) + 1.0)
    with pytest.raises(CircleFitError, match="at least 4"):
        fit_circle([0.0, 1.0, 0.0], [0.0, 0.0, 1.0])


# --- small statistics ------------------------------------------------------------------------


def test_circular_mean_across_north_and_first_crossing():
    assert circular_stats(np.array([359.0, 1.0, 3.0, 357.0])).mean == pytest.approx(0.0, abs=1e-12)
    assert circular_stats(np.array([170.0, -170.0])).mean == pytest.approx(-180.0, abs=1e-9)
    t = np.array([0.0, 1.0, 2.0, 3.0])
    v = np.array([0.0, 2.0, 4.0, 6.0])
    assert first_crossing(t, v, 4.5, 0.0) == pytest.approx(2.25)
    assert first_crossing(t, v, 7.0, 0.0) is None
    s = mean_stats(np.array([1.0, 2.0, 3.0, np.nan]))
    assert (s.mean, s.std, s.n) == (2.0, 1.0, 3)


# --- Table 1 and the comparison --------------------------------------------------------------


def test_table1_percent_differences_worked_example():
    # The study's real means (Table 1 of the validation study) beside twin means; % = 100 (twin - real) / |real|.
    real = {"10/10": (10.77, 9.92), "20/0": (19.65, 0.183), "35/0": (32.48, 0.15), "20/-6": (19.92, -5.76),
            "35/-12": (32.30, -11.82)}
    twin = {"10/10": (10.67, 9.85), "20/0": (19.84, 0.476), "35/0": (34.90, 0.0), "20/-6": (20.11, -5.67),
            "35/-12": (34.85, -11.99)}
    expected_pct = {  # worked by hand
        "10/10": (-0.10 / 10.77 * 100, -0.07 / 9.92 * 100),  # -0.9285 %, -0.7056 %
        "20/0": (0.19 / 19.65 * 100, 0.293 / 0.183 * 100),  # +0.9669 %, +160.1 %
        "35/0": (2.42 / 32.48 * 100, -0.15 / 0.15 * 100),  # +7.451 %, -100 %
        "20/-6": (0.19 / 19.92 * 100, 0.09 / 5.76 * 100),  # +0.9538 %, +1.5625 % (less negative)
        "35/-12": (2.55 / 32.30 * 100, -0.17 / 11.82 * 100),  # +7.895 %, -1.438 %
    }
    for test, (front, rear) in real.items():
        for k, (r, tw) in enumerate(zip((front, rear), twin[test])):
            row = difference_row(r, tw)
            assert row["difference_pct"] == pytest.approx(expected_pct[test][k], rel=1e-9)
            assert row["difference"] == pytest.approx(tw - r, abs=1e-12)
    assert expected_pct["20/0"][1] == pytest.approx(160.1, abs=0.05)  # the study's 160 % rear figure
    assert percent_difference(0.0, 0.3) is None and percent_difference(None, 1.0) is None


def test_compare_recovers_the_time_offset_of_a_shifted_twin(sim_dir):
    real = sim_log(sim_dir, "turn_35_-12", params="real", seed=1)
    twin = sim_log(sim_dir, "turn_35_-12", params="real", seed=7, start_s=START_S + 123.4567)
    c = compare_logs(real.path, twin.path)
    assert c["alignment"] == "yaw_rate"
    assert c["time_offset_s"] == pytest.approx(real.start_s - twin.start_s, abs=0.005)
    # Same tractor, independent noise: the heading error is the two sensors' 0.05 deg noise.
    assert 0.04 < c["heading_rmse_deg"] < 0.1 and c["heading_max_error_deg"] < 0.4
    assert all(abs(r["difference_deg"]) < 0.01 for r in c["table1"])
    assert abs(c["figures"]["turn_radius_m"]["difference"]) < 0.01


def test_compare_real_and_twin_against_the_truth(sim_dir):
    real = sim_log(sim_dir, "turn_35_-12", params="real", seed=1)
    twin = sim_log(sim_dir, "turn_35_-12", params="default", seed=3, start_s=START_S + 50.0)
    c = compare_logs(real.path, twin.path)
    # Table 1: each mean is the truth over its own window, and % is recomputed from them.
    for row, axle in zip(c["table1"], ("front", "rear")):
        assert abs(row["real_mean_deg"] - true_mean(real, f"{axle}_axle_angle_deg", tuple(c["real"]["window_s"]))) < 0.01
        assert abs(row["twin_mean_deg"] - true_mean(twin, f"{axle}_axle_angle_deg", tuple(c["twin"]["window_s"]))) < 0.01
        assert row["difference_pct"] == pytest.approx(
            100 * (row["twin_mean_deg"] - row["real_mean_deg"]) / abs(row["real_mean_deg"]), rel=1e-12)
    assert c["table1"][0]["setpoint_deg"] == 35.0 and c["table1"][1]["setpoint_deg"] == -12.0
    # Heading: the true error at the real heading times, with the offset the alignment found.
    off = c["time_offset_s"]
    assert abs(off - (real.start_s - twin.start_s)) < 0.2  # slower real actuators: a small extra lag
    from gtrac_id.analysis.logdata import read_log_data

    tr, _ = read_log_data(real.path).signal(127250, "heading_deg")
    span = c["real"]["span_s"]
    tr = tr[(tr >= span[0]) & (tr <= span[1])]
    h_real = np.interp(tr - real.start_s, real.run["time_s"], np.unwrap(real.run["heading_deg"], period=360.0))
    h_twin = np.interp(tr - off - twin.start_s, twin.run["time_s"], np.unwrap(twin.run["heading_deg"], period=360.0))
    err = (h_twin - h_real + 180.0) % 360.0 - 180.0
    assert np.sqrt(np.mean(err**2)) > 1.0  # the twin really differs
    assert c["heading_rmse_deg"] == pytest.approx(np.sqrt(np.mean(err**2)), abs=0.02)
    assert c["heading_max_error_deg"] == pytest.approx(np.max(np.abs(err)), abs=0.2)
    radius = c["figures"]["turn_radius_m"]
    assert radius["difference"] == pytest.approx(radius["twin"] - radius["real"], abs=1e-12)


def test_compare_acceleration_aligns_the_full_throttle_steps(sim_dir):
    real = sim_log(sim_dir, "acceleration", params="real")
    twin = sim_log(sim_dir, "acceleration", seed=2, start_s=START_S - 17.25)
    c = compare_logs(real.path, twin.path)
    assert c["alignment"] == "speed_command_step" and c["table1"] == []
    assert c["time_offset_s"] == pytest.approx(17.25, abs=1e-6)
    t90 = c["figures"]["time_to_90pct_top_speed_s"]
    assert t90["difference"] == pytest.approx(c["twin"]["time_to_90pct_top_speed_s"] - c["real"]["time_to_90pct_top_speed_s"])
    assert t90["difference"] < -0.5  # the default tractor is quicker than the 'real' one
    assert c["heading_rmse_deg"] < 0.2  # both drive straight north


def test_compare_refuses_different_tests(sim_dir):
    a = sim_log(sim_dir, "turn_35_-12")
    b = sim_log(sim_dir, "acceleration", params="real")
    with pytest.raises(UsageError, match="compare logs of the same test") as err:
        compare_logs(a.path, b.path)
    assert "\n" not in str(err.value)
