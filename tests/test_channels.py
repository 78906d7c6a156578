"""Canonical channels: conversions and resampling, against values worked out by hand."""

import numpy as np
import pytest

from gtrac_id.bus.channels import CANONICAL_CHANNELS, channels_of_message, resample


def test_guidance_curvature_is_negated_and_per_metre():
    # ISO 11783-7: positive curvature turns to the right, in 1/km.  A left turn of
    # radius 20 m is -50 1/km on the bus and +0.05 1/m in ISO 8855.
    out = channels_of_message(44032, {"EstimatedCurvature": np.array([-50.0, 25.0])})
    assert out["curvature_per_m"] == pytest.approx([0.05, -0.025])
    out = channels_of_message(44288, {"CurvatureCmd": np.array([-50.0])})
    assert out["curvature_cmd_per_m"] == pytest.approx([0.05])


def test_vdc2_signs_are_iso8855():
    # J1939-71 VDC2: positive yaw rate and lateral acceleration turn counter-clockwise.
    out = channels_of_message(
        61449, {"YawRate": np.array([0.1]), "LateralAcceleration": np.array([1.0]), "LongitudinalAcceleration": np.array([0.5])}
    )
    assert out["yaw_rate_dps"] == pytest.approx([np.degrees(0.1)])
    assert out["ay_mps2"] == pytest.approx([1.0])
    assert out["ax_mps2"] == pytest.approx([0.5])


def test_speeds_signed_by_direction():
    s = {"WheelBasedMachineSpeed": np.array([1.5, 1.5, 1.5]), "WheelBasedMachineDirection": np.array([0.0, 1.0, np.nan])}
    assert channels_of_message(65096, s)["wheel_speed_mps"] == pytest.approx([-1.5, 1.5, 1.5])
    s = {"TargetSpeed": np.array([2.0, 2.0]), "Direction": np.array([0.0, 1.0])}
    assert channels_of_message(65298, s)["speed_cmd_mps"] == pytest.approx([-2.0, 2.0])


def test_heading_compass_degrees_and_magnetic_variation():
    s = {"Heading": np.array([np.pi / 2, 0.1]), "HeadingReference": np.array([0.0, 1.0]), "Variation": np.array([0.0, -0.2])}
    out = channels_of_message(127250, s)["heading_deg"]
    assert out[0] == pytest.approx(90.0)
    assert out[1] == pytest.approx(np.degrees(-0.1) % 360.0)


def test_message_without_needed_signal_carries_nothing():
    assert channels_of_message(61444, {"SomethingElse": np.zeros(2)}) == {}
    assert channels_of_message(12345, {"x": np.zeros(2)}) == {}


def test_resample_interpolates_and_never_bridges_gaps():
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.7, 0.8])  # a 0.4 s hole between 0.3 and 0.7
    v = 10 * t
    out = resample({"engine_speed_rpm": (t, v)}, 20.0)
    grid = out["time_s"]
    assert grid[0] == 0.0 and grid[-1] == pytest.approx(0.8)
    val = out["engine_speed_rpm"]
    inside = (grid <= 0.3 + 1e-9) | (grid >= 0.7 - 1e-9)
    assert np.allclose(val[inside], 10 * grid[inside])
    assert np.isnan(val[~inside]).all() and (~inside).sum() == 7


def test_resample_heading_wraps():
    t = np.array([0.0, 1.0])
    out = resample({"heading_deg": (t, np.array([350.0, 10.0]))}, 2.0)
    assert out["heading_deg"] == pytest.approx([350.0, 0.0, 10.0])


def test_canonical_channel_names_have_units():
    units = ("_deg", "_rpm", "_pct", "_nm", "_mps", "_m", "_dps", "_mps2", "_radps", "_per_m", "_ratio")
    assert all(c.endswith(units) for c in CANONICAL_CHANNELS)
