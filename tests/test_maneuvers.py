"""Finding the tests in a log: classification, steady windows, manifest overrides."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gtrac_id.analysis.logdata import command_profile, read_log_data
from gtrac_id.analysis.maneuvers import classify, command_stretches, find_tests
from gtrac_id.errors import UnreadableLogError
from gtrac_id.manifest import ManifestEntry
from metrics_sim import sim_log


@pytest.fixture(scope="session")
def sim_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("metrics_sim")


# (scenario, options) -> (kind, name, crab)
CASES = [
    ("turn_35_-12", {}, ("turn", "turn_35_-12", False)),
    ("turn_15_-5", {"params": "real"}, ("turn", "turn_15_-5", False)),
    ("crab_8_8", {"params": "real"}, ("turn", "turn_8_8", True)),
    ("min_turn", {"params": "real"}, ("min_turn_radius", "min_turn_radius", False)),
    ("acceleration", {"params": "real"}, ("acceleration", "acceleration", False)),
    ("identification", {"params": "real"}, ("other", None, False)),
    ("limited_step", {}, ("other", None, False)),
    ("turn_35_-12", {"commands": False}, ("other", None, False)),
]


@pytest.mark.parametrize("scenario, options, expected", CASES,
                         ids=[f"{c[0]}{'' if c[1].get('commands', True) else '-no-commands'}" for c in CASES])
def test_every_scenario_kind_is_classified(sim_dir, scenario, options, expected):
    log = sim_log(sim_dir, scenario, **options)
    data = read_log_data(log.path)
    seg, found = classify(data)
    assert (seg.test, seg.name, seg.crab) == expected
    assert found == (0 if expected[0] == "other" else 1)
    if seg.test == "other":  # the whole log
        assert seg.window_s == data.time_span_s and seg.window_source == "log"


def test_turn_window_is_settled_and_holds_whole_circles(sim_dir):
    log = sim_log(sim_dir, "turn_15_-5", params="real")
    seg, _ = classify(read_log_data(log.path))
    run, t = log.run, log.run["time_s"] + log.start_s
    inside = log.window_run(seg.window_s)
    # After the transient: the true yaw rate and axle angles are at their final values.
    final_rate = run["yaw_rate_dps"][inside][-1]
    assert np.max(np.abs(run["yaw_rate_dps"][inside] - final_rate)) < 0.005 * abs(final_rate)
    assert np.ptp(run["front_axle_angle_deg"][inside]) < 0.01
    # ...and the true heading turns through exactly one whole circle (16 s of the 36 s hold
    # go to the transient and the 1.2-circle remainder).
    psi = np.unwrap(run["heading_deg"][inside], period=360.0)
    assert abs(abs(psi[-1] - psi[0]) - 360.0) < 0.5
    assert seg.circles == 1.0
    # It ends at the last command frame before the speed ramp's first lower value (the
    # ramp starts from the held value at 42 s; its first lower sample, at 42.02 s, goes
    # out with the speed command frame of 42.039 s).
    assert 42.0 <= seg.window_s[1] - log.start_s < 42.0391
    assert seg.span_s[0] - log.start_s == pytest.approx(6.0191, abs=1e-6)  # first frame of the step's value
    assert t[inside][0] > seg.settled_s - 1e-3


def test_acceleration_window_runs_from_the_full_throttle_frame_to_the_drop(sim_dir):
    log = sim_log(sim_dir, "acceleration", params="real")
    data = read_log_data(log.path)
    seg, _ = classify(data)
    t, v = data.signal(65298, "speed_cmd_mps")
    first = t[np.flatnonzero(np.abs(v - 11.11) < 1e-6)[0]]
    assert seg.window_s[0] == first
    # the command steps at 2 s; the first SpeedCommand to carry it goes out at 2.0191 s
    assert seg.window_s[0] - log.start_s == pytest.approx(2.0191, abs=1e-6)
    drop = t[(t > first) & (v < 11.11 - 1e-6)][0]
    assert seg.window_s[1] == drop == pytest.approx(log.start_s + 32.0191, abs=1e-6)
    assert seg.speed_cmd_mps == pytest.approx(11.11)


def test_command_stretches_split_on_changes_nan_and_gaps():
    t = np.array([0.0, 0.02, 0.04, 0.06, 0.5, 0.52, 0.54])
    a = np.array([1.0, 1.0, 1.004, 2.0, 2.0, np.nan, np.nan])
    assert command_stretches(t, [a], [0.005]) == [(0, 2), (3, 3), (4, 4), (5, 6)]


def test_manifest_overrides_kind_name_and_window(sim_dir):
    log = sim_log(sim_dir, "turn_35_-12")
    data = read_log_data(log.path)
    auto, _ = classify(data)
    window = (log.start_s + 20.0, log.start_s + 30.0)
    seg, _ = classify(data, ManifestEntry(log=log.path, test="my_turn", window_s=window))
    assert (seg.test, seg.name, seg.window_s, seg.window_source) == ("turn", "my_turn", window, "manifest")
    assert seg.front_cmd_deg == auto.front_cmd_deg == 35.0
    seg, _ = classify(data, ManifestEntry(log=log.path, test="identification", test_kind="identification"))
    assert (seg.test, seg.name, seg.window_s) == ("other", "identification", data.time_span_s)
    seg, _ = classify(data, ManifestEntry(log=log.path, test_kind="min_turn_radius"))
    assert seg.test == "min_turn_radius" and seg.window_s == auto.window_s


def test_find_tests_sees_nothing_in_the_identification_run(sim_dir):
    data = read_log_data(sim_log(sim_dir, "identification", params="real").path)
    prof = command_profile(data)
    assert prof.has_steer and prof.has_speed
    assert find_tests(data, prof) == []


def test_unreadable_log_is_one_line(tmp_path):
    bad = tmp_path / "garbage.log"
    bad.write_text("this is not a CAN log\n")
    with pytest.raises(UnreadableLogError) as err:
        read_log_data(bad)
    assert str(bad) in str(err.value) and "\n" not in str(err.value)
