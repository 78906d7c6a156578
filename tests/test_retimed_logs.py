"""Logs as real loggers write them (issue 17): decode, metrics, compare and replay of
simulated logs re-timed (tests/retiming.py) with timestamp jitter, USB bursts, clock
drift, dropped frames, logger overflows of seconds, clock ticks and other clocks.

Each log is simulated once (``metrics_sim``'s logs, shared with test_metrics.py) and
re-timed many times.  The metrics of a re-timed log are held to the truth of the
simulation with the tolerances the clean logs' tests use (README: 0.01 deg, 0.2 % or
1 cm, 0.05 s, 0.03 m/s).  The default run takes each perturbation alone on the turn or
the acceleration test where it matters and all of them together on every test;
``GTRAC_ID_SLOW_TESTS=1`` runs every perturbation on every test.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

from gtrac_id.analysis.circle import fit_circle
from gtrac_id.analysis.comparison import compare_logs
from gtrac_id.analysis.logdata import read_log_data
from gtrac_id.analysis.maneuvers import classify, find_tests, logger_gaps
from gtrac_id.analysis.metrics import log_metrics
from gtrac_id.fleet.tasks import shared_database
from gtrac_id.can.stream import LogDecoder
from gtrac_id.cli import main
from metrics_sim import START_S, sim_log, true_crossing, true_mean
from retiming import Retiming, read_frames, retime

SLOW = os.environ.get("GTRAC_ID_SLOW_TESTS") == "1"
TRACK_M = 1.9

#: Where the overflow falls in each log (s from its first frame, duration): inside the
#: steady window of the turns, in the approach to top speed of the acceleration test.
#: The minimum turn radius test (39 deg/s) loses 7 s, 270 deg of heading.
GAPS = {"turn_35_-12": (24.0, 4.0), "min_turn": (20.0, 7.0), "acceleration": (12.0, 4.0)}


def perturbations(gap: tuple[float, float]) -> dict[str, tuple[Retiming, str]]:
    """Name -> (retiming, suffix of the log written)."""
    return {
        "jitter": (Retiming(jitter_s=0.002, seed=21), ".log"),
        "jitter-unordered": (Retiming(jitter_s=0.002, monotonic=False, seed=22), ".log"),
        "bursts": (Retiming(burst_max=8, seed=23), ".blf"),
        "drift-fast": (Retiming(drift_ppm=200.0), ".log"),
        "drift-slow": (Retiming(drift_ppm=-200.0), ".mcap"),
        "drops": (Retiming(drop_fraction=0.02, drop_run=10, seed=24), ".log"),
        "gap": (Retiming(gaps=(gap,)), ".log"),
        # PCAN-View's TRC 1.1 stamps in whole ms; python-can writes TRC 2.1 (us), so the
        # ticks are the logger's and the file is 2.1
        "ticks-1ms": (Retiming(quantum_s=1e-3), ".trc"),
        "ticks-10us": (Retiming(quantum_s=1e-5), ".asc"),
        "clock-zero": (Retiming(clock="zero"), ".log"),
        "clock-shifted": (Retiming(clock=-5 * 3600.0 + 0.25), ".csv"),
        "all": (Retiming(jitter_s=0.002, burst_max=8, drift_ppm=200.0, drop_fraction=0.02, drop_run=10, gaps=(gap,),
                         quantum_s=1e-3, clock="zero", seed=25), ".log"),
    }


NAMES = list(perturbations((0.0, 1.0)))
#: Formats whose reader gives times from the first frame, not the logger's clock.
RELATIVE = {".asc", ".trc"}
#: The default run's cases: what each perturbation can break (the rest with SLOW).
DEFAULT = {
    "turn_35_-12": {"bursts", "gap", "ticks-1ms", "clock-zero", "jitter-unordered", "all"},
    "min_turn": {"gap", "all"},
    "acceleration": {"jitter", "drift-fast", "drops", "gap", "ticks-1ms", "all"},
}
SCENARIOS = {"turn_35_-12": "default", "min_turn": "real", "acceleration": "real"}


def cases(scenarios=SCENARIOS, default=DEFAULT):
    out = []
    for sc in scenarios:
        for name in NAMES:
            marks = () if SLOW or name in default.get(sc, ()) else (pytest.mark.skip(reason="GTRAC_ID_SLOW_TESTS=1"),)
            out.append(pytest.param(sc, name, id=f"{sc}-{name}", marks=marks))
    return out


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("metrics_sim")


_FRAMES: dict = {}
_CLEAN: dict = {}


def source(sim_dir: Path, scenario: str):
    """The simulated log (once per session), its frames and its clean metrics."""
    log = sim_log(sim_dir, scenario, params=SCENARIOS[scenario])
    if scenario not in _FRAMES:
        _FRAMES[scenario] = read_frames(log.path)
        _CLEAN[scenario] = log_metrics(log.path, params=log.params, track_m=TRACK_M)
    return log, _FRAMES[scenario], _CLEAN[scenario]


class Retimed:
    """A re-timed log and the map from its times back to the source's (true) times."""

    def __init__(self, path: Path, retiming: Retiming, stats, suffix: str) -> None:
        self.path, self.retiming, self.stats = path, retiming, stats
        self.base = stats.stamp_s[0] if suffix in RELATIVE else 0.0

    def stamp_error(self, pgn: int) -> np.ndarray:
        """Each written frame of one PGN: its stamp's error, the clock undone, s."""
        st = self.stats
        frames = _FRAMES_BY_PATH[self.path]
        mine = ((frames.can_id[st.kept] >> 8) & 0x3FFFF) == pgn
        return self.true_time(st.stamp_s[mine] - self.base) - st.true_s[mine]

    def true_time(self, t):
        """Source (true) time of log time t, s (the clock undone; jitter and ticks stay)."""
        st = self.stats
        stamp = np.asarray(t, np.float64) + self.base
        return st.source_first_s + (stamp - st.origin_s) / (1.0 + 1e-6 * self.retiming.drift_ppm)


_FRAMES_BY_PATH: dict = {}


def retimed(tmp_path: Path, frames, scenario: str, name: str) -> Retimed:
    r, suffix = perturbations(GAPS[scenario])[name]
    path = tmp_path / f"{scenario}-{name}{suffix}"
    _FRAMES_BY_PATH[path] = frames
    return Retimed(path, r, retime(frames, path, r), suffix)


def _radius_tol(r: float) -> float:
    return max(0.002 * r, 0.01)


# --- decode: every frame accounted for ---------------------------------------------------------


def _counts(chunks):
    dec = LogDecoder(shared_database())
    per_pgn: dict[int, int] = {}
    for chunk in chunks:
        for ms in dec.feed(chunk):
            per_pgn[ms.pgn] = per_pgn.get(ms.pgn, 0) + int(ms.time_s.size)
    return dec.counts.to_dict(), per_pgn


_DECODE_FORMATS = [".log", ".log.gz", ".asc", ".blf", ".trc", ".csv", ".mcap"]


@pytest.mark.parametrize("name, suffix", [(n, ".log") for n in NAMES] + [("all", s) for s in _DECODE_FORMATS[1:]])
def test_every_frame_written_is_read_and_decoded(sim_dir, tmp_path, name, suffix):
    log, frames, _ = source(sim_dir, "turn_35_-12")
    r, _ = perturbations(GAPS["turn_35_-12"])[name]
    path = tmp_path / f"retimed{suffix}"
    st = retime(frames, path, r)
    from gtrac_id.can.io import read_log

    counts, per_pgn = _counts(read_log(path))
    assert counts["records"] == counts["frames"] == st.frames_written == st.frames_in - st.dropped
    assert counts["malformed_records"] == 0
    assert counts["frames"] == counts["decoded_frames"] + counts["transport_frames"] + counts["unknown_frames"]
    # the same frames with their true stamps, in memory: the same accounting, and the same
    # messages (no fast packet or BAM is lost or made by the new stamps)
    kept = frames.select(st.kept)
    kept.records = len(kept)
    want, want_pgn = _counts([kept])
    assert counts == want and per_pgn == want_pgn
    if name == "all":
        assert st.dropped_in_gaps > 0 and st.dropped_random == round(0.02 * (st.frames_in - st.dropped_in_gaps))


def test_decode_command_accounts_for_a_retimed_log(sim_dir, tmp_path):
    _, frames, _ = source(sim_dir, "turn_35_-12")
    r, _ = perturbations(GAPS["turn_35_-12"])["all"]
    path = tmp_path / "all.log"
    st = retime(frames, path, r)
    summary = tmp_path / "summary.json"
    assert main(["decode", str(path), "-o", str(tmp_path / "all.parquet"), "--summary-json", str(summary), "-q"]) == 0
    s = json.loads(summary.read_text())
    assert s["records"] == s["frames"] == st.frames_written and s["malformed_records"] == 0
    assert s["frames"] == s["decoded_frames"] + s["transport_frames"] + s["unknown_frames"]
    assert s["time_span_s"]["start"] == pytest.approx(st.stamp_s[0], abs=1e-6)  # the clock from zero


# --- metrics: the figures of the clean logs, within the same tolerances -------------------------


@pytest.mark.parametrize("scenario, name", [c for c in cases() if c.values[0] != "acceleration"])
def test_turn_metrics_of_a_retimed_log_match_the_truth(sim_dir, tmp_path, scenario, name):
    log, frames, clean = source(sim_dir, scenario)
    rt = retimed(tmp_path, frames, scenario, name)
    e = log_metrics(rt.path, params=log.params, track_m=TRACK_M)
    assert (e["test"], e["name"], e["tests_found"]) == (clean["test"], clean["name"], 1)
    w = tuple(float(x) for x in rt.true_time(e["window_s"]))
    # the same window: its ends move by a frame's stamp error at most (a burst's 20 ms,
    # a lost frame's 20 ms); a logger gap inside it does not end it
    assert np.abs(np.subtract(w, clean["window_s"])).max() < 0.05
    assert e["circles"] == pytest.approx(clean["circles"], abs=0.01)
    for axle in ("front", "rear"):
        err = e[f"{axle}_axle_angle_mean_deg"] - true_mean(log, f"{axle}_axle_angle_deg", w)
        assert abs(err) < 0.01
        assert abs(err) < 5 * e[f"{axle}_axle_angle_mean_deg_sem"]
        assert e[f"{axle}_axle_angle_cmd_deg"] == clean[f"{axle}_axle_angle_cmd_deg"]
    m = log.window_run(w)
    antenna = fit_circle(log.run["x_m"][m][::5], log.run["y_m"][m][::5])
    assert abs(e["turn_radius_m"] - antenna.radius_m) < _radius_tol(antenna.radius_m)
    rear = fit_circle(log.sim["x_m"][m][::5], log.sim["y_m"][m][::5])
    assert abs(e["rear_axle_turn_radius_m"] - rear.radius_m) < _radius_tol(rear.radius_m)
    assert abs(e["turning_diameter_iso789_m"] - clean["turning_diameter_iso789_m"]) < 2 * _radius_tol(
        clean["turning_diameter_iso789_m"] / 2)
    assert e["speed_mean_mps"] == pytest.approx(clean["speed_mean_mps"], abs=0.003)
    # the yaw rate is per second of the logger's clock: 200 ppm of it
    assert e["yaw_rate_mean_dps"] == pytest.approx(clean["yaw_rate_mean_dps"], rel=3e-4, abs=0.01)


@pytest.mark.parametrize("scenario, name", [c for c in cases() if c.values[0] == "acceleration"])
def test_acceleration_metrics_of_a_retimed_log_match_the_truth(sim_dir, tmp_path, scenario, name):
    log, frames, clean = source(sim_dir, scenario)
    rt = retimed(tmp_path, frames, scenario, name)
    e = log_metrics(rt.path)
    assert (e["test"], e["tests_found"]) == ("acceleration", 1)
    # the step and the drop are the first frames of their commands: a lost frame moves
    # them by a command period, a burst by up to its 20 ms
    assert np.abs(rt.true_time(e["window_s"]) - np.asarray(clean["window_s"])).max() < 0.025
    t_step, t_drop = clean["window_s"]  # the true frames
    t = log.run["time_s"] + log.start_s
    top_w = (t >= t_drop - 5.0) & (t <= t_drop)
    for speed, top_key, t90_key in (("ground_speed_mps", "top_speed_mps", "time_to_90pct_top_speed_s"),
                                    ("wheel_speed_mps", "wheel_top_speed_mps", "wheel_time_to_90pct_top_speed_s")):
        top = log.run[speed][top_w].mean()
        assert abs(e[top_key] - top) < 0.03
        t90 = true_crossing(t, log.run[speed], 0.9 * top, t_step) - t_step
        assert abs(e[t90_key] - t90) < 0.05
    eng = log.run["engine_speed_rpm"]
    final = eng[top_w].mean()
    assert abs(e["engine_speed_final_rpm"] - final) < 2.0
    assert abs(e["engine_speed_start_rpm"] - eng[(t >= t_step - 1) & (t < t_step)].mean()) < 2.0
    load = (t >= t_step) & (t <= t_drop)
    k0 = np.flatnonzero(eng[load] >= 0.95 * final)[0]
    te, ee = t[load][k0:], eng[load][k0:]
    k = int(np.argmin(ee))
    assert abs(e["engine_speed_min_rpm"] - ee[k]) < 5.0
    assert abs(e["engine_speed_min_time_s"] - (te[k] - t_step)) < 0.1
    back = np.flatnonzero(ee[k:] >= 0.99 * final)[0]
    assert abs(e["engine_speed_recovery_s"] - (te[k + back] - te[k])) < 0.1
    g, wv = log.run["ground_speed_mps"][top_w].mean(), log.run["wheel_speed_mps"][top_w].mean()
    assert abs(e["wheel_slip_pct"] - 100 * (1 - g / wv)) < 0.05
    acc = (t >= t_step) & (t <= t_step + e["time_to_90pct_top_speed_s"]) & (log.run["wheel_speed_mps"] > 0.5)
    slip = 100 * (1 - log.run["ground_speed_mps"][acc] / log.run["wheel_speed_mps"][acc])
    # The slip is largest just after the wheels pass 0.5 m/s, at 2 m/s^2: there a time
    # error d between the radar's and the wheels' moving means (5 samples each) moves the
    # slip by 100 a d / v percent, 0.25 per ms.  Stamp jitter limits it so: the clean
    # tolerance plus two standard deviations of d, measured on the frames written.
    k = int(np.argmax(slip))
    a = np.gradient(log.run["ground_speed_mps"], log.run["time_s"])[acc][k]
    spread = np.sqrt(sum(np.var(rt.stamp_error(pgn)) for pgn in (65096, 65097)) / 5.0)
    assert abs(e["wheel_slip_max_pct"] - slip.max()) < 0.3 + 100.0 * a * 2.0 * spread / log.run["wheel_speed_mps"][acc][k]


def test_metrics_command_on_retimed_logs(sim_dir, tmp_path, capsys):
    _, frames, clean = source(sim_dir, "turn_35_-12")
    paths = [retimed(tmp_path, frames, "turn_35_-12", n).path for n in ("all", "clock-shifted")]
    out = tmp_path / "m.json"
    assert main(["metrics", *map(str, paths), "--no-manifest", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    for entry in doc["tests"]:
        assert entry["test"] == "turn" and entry["name"] == "turn_35_-12"
        assert entry["front_axle_angle_mean_deg"] == pytest.approx(clean["front_axle_angle_mean_deg"], abs=0.01)
    assert doc["tests"][0]["window_s"][1] < 100.0  # log time: the clock from zero
    assert main(["metrics", str(paths[0]), "--no-manifest"]) == 0
    assert "turn_35_-12" in capsys.readouterr().out


# --- the test finder: a logger gap is not a watchdog stop ---------------------------------------


def test_a_gap_in_the_commands_alone_still_ends_the_stretch(sim_dir, tmp_path):
    """The automation computer silent for 1 s while the bus is logged: the tractor's
    watchdog stopped it, whatever the log shows afterwards."""
    log, frames, clean = source(sim_dir, "turn_35_-12")
    rel = frames.timestamp_s - frames.timestamp_s[0]
    pgn = (frames.can_id >> 8) & 0x3FFFF
    silent = np.isin(pgn, (65297, 65298)) & (rel >= 24.0) & (rel < 25.0)
    path = tmp_path / "silent.log"
    from gtrac_id.can.io import write_log

    write_log(path, frames.select(~silent))
    seg, found = classify(read_log_data(path))
    assert seg.span_s[1] < frames.timestamp_s[0] + 24.0 or seg.span_s[0] > frames.timestamp_s[0] + 25.0
    assert seg.span_s != tuple(clean["span_s"])
    # the same second lost by the logger (everything) is bridged
    path = tmp_path / "overflow.log"
    retime(frames, path, Retiming(gaps=((24.0, 1.0),)))
    seg, found = classify(read_log_data(path))
    assert found == 1 and seg.span_s == pytest.approx(tuple(clean["span_s"]), abs=1e-6)


def test_a_logger_gap_over_a_watchdog_stop_ends_the_stretch(tmp_path):
    """The logger lost 2 s in which the tractor slowed to a stop (as its watchdog would
    have it): the same commands either side, but not one stretch."""
    from gtrac_id.model.scenarios import FRONT, MAX_ACCEL, REAR, SPEED, STATUS, Scenario, Setpoints, hold, ramp
    from gtrac_id.sim.logs import write_scenario_log

    segs = (hold(MAX_ACCEL, 0.0, 40.0, 0.5), hold(SPEED, 0.0, 1.0, 0.0), ramp(SPEED, 1.0, 4.0, 1.5, from_=0.0),
            hold(SPEED, 4.0, 24.0, 1.5), hold(SPEED, 24.0, 25.5, 0.0), hold(SPEED, 25.5, 40.0, 1.5),
            hold(FRONT, 0.0, 6.0, 0.0), hold(FRONT, 6.0, 40.0, 35.0), hold(REAR, 0.0, 6.0, 0.0),
            hold(REAR, 6.0, 40.0, -12.0), hold(STATUS, 0.0, 40.0, 1))
    sc = Scenario("stop", "a turn with a stop", "turn", Setpoints(35.0, -12.0, 1.5), 40.0, segs)
    real = tmp_path / "stop.log"
    write_scenario_log(real, sc, model="kinematic", seed=1, noise=True)
    frames = read_frames(real)
    path = tmp_path / "stop-gap.log"
    st = retime(frames, path, Retiming(gaps=((23.9, 2.0),)))  # the 0 m/s commands are all lost
    data = read_log_data(path)
    assert logger_gaps(data) == ()  # the speed fell by half across it: a stop
    a, b = st.source_first_s + 23.9, st.source_first_s + 25.9
    tests = find_tests(data)
    assert len(tests) == 2 and all(s.span_s[1] < a or s.span_s[0] > b for s in tests)
    # the same gap over steady driving (earlier in the same log) is bridged
    steady = tmp_path / "steady-gap.log"
    retime(frames, steady, Retiming(gaps=((14.0, 2.0),)))
    data = read_log_data(steady)
    assert len(logger_gaps(data)) == 1
    assert [s.test for s in find_tests(data)] == ["turn", "turn"]  # before and after the stop


# --- compare: any clock offset --------------------------------------------------------------------


def _offset_truth(sr, st, real, twin) -> float:
    """real time - twin time of one event: both clocks undone to the sources'."""
    return (sr.origin_s - sr.source_first_s) - (st.origin_s - st.source_first_s) + (real.start_s - twin.start_s)


COMPARE_CASES = {  # name -> (real retiming, twin retiming)
    "epoch-vs-zero": (Retiming(), Retiming(clock="zero")),
    "zero-vs-epoch": (Retiming(clock="zero"), Retiming()),
    "hours": (Retiming(), Retiming(clock=-7 * 3600.0 + 0.3)),
    "1e9-apart": (Retiming(), Retiming(clock=1e9)),
    "all": (Retiming(jitter_s=0.002, burst_max=8, drift_ppm=200.0, drop_fraction=0.02, drop_run=10,
                     gaps=((24.0, 4.0),), quantum_s=1e-5, seed=31),
            Retiming(jitter_s=0.002, burst_max=8, drift_ppm=-150.0, drop_fraction=0.02, drop_run=10,
                     gaps=((30.0, 3.0),), quantum_s=1e-3, clock="zero", seed=32)),
}


@pytest.mark.parametrize("name", [pytest.param(n, marks=() if SLOW or n in ("epoch-vs-zero", "all") else
                                               (pytest.mark.skip(reason="GTRAC_ID_SLOW_TESTS=1"),))
                                  for n in COMPARE_CASES])
def test_compare_aligns_twins_on_any_clock(sim_dir, tmp_path, name):
    real = sim_log(sim_dir, "turn_35_-12", params="real", seed=1)
    twin = sim_log(sim_dir, "turn_35_-12", params="real", seed=7, start_s=START_S + 123.4567)
    rr, rt = COMPARE_CASES[name]
    a, b = tmp_path / "real.log", tmp_path / "twin.log"
    sr, st = retime(real.path, a, rr), retime(twin.path, b, rt)
    c = compare_logs(a, b)
    assert c["alignment"] == "yaw_rate"
    truth = _offset_truth(sr, st, real, twin)
    if name == "all":
        # 350 ppm apart: the clocks part by 16 ms over the log, and one offset is the best
        # fit of them (the middle); the heading error grows by the yaw rate times that
        assert abs(c["time_offset_s"] - truth - 350e-6 * 22.0) < 0.01
        assert 0.04 < c["heading_rmse_deg"] < 0.3
    else:
        assert c["time_offset_s"] == pytest.approx(truth, abs=1e-4)
        assert 0.04 < c["heading_rmse_deg"] < 0.1  # the two sensors' 0.05 deg noise, as unshifted
    assert all(abs(r["difference_deg"]) < 0.01 for r in c["table1"])
    assert abs(c["figures"]["turn_radius_m"]["difference"]) < 0.01


def test_compare_command_prints_offsets_between_clocks_sensibly(sim_dir, tmp_path, capsys):
    real = sim_log(sim_dir, "turn_35_-12", params="real", seed=1)
    twin = sim_log(sim_dir, "turn_35_-12", params="real", seed=7, start_s=START_S + 123.4567)
    a, b = tmp_path / "real.log", tmp_path / "twin.asc"  # ASC: a clock from zero
    retime(real.path, a, Retiming())
    st = retime(twin.path, b, Retiming())
    assert main(["compare", str(a), str(b)]) == 0
    text = capsys.readouterr().out
    line = next(ln for ln in text.splitlines() if "aligned by" in ln)
    assert "real clock epoch, twin clock from zero" in line and "+ -" not in line
    assert not re.search(r"\d{7,}", line)  # no epoch seconds
    assert "in step with the real log" in line  # the same tractor: no lag from the test start
    assert main(["compare", str(a), str(b), "--json", str(tmp_path / "c.json")]) == 0
    c = json.loads((tmp_path / "c.json").read_text())["comparisons"][0]
    assert c["time_offset_s"] == pytest.approx(st.stamp_s[0] - (twin.start_s - real.start_s), abs=1e-3)
    assert c["time_offset_s"] > 1.7e9  # the exact offset, in the JSON
    # two epoch clocks 123 s apart: the offset as it is, signed
    retime(twin.path, tmp_path / "twin.log", Retiming())
    assert main(["compare", str(real.path), str(tmp_path / "twin.log")]) == 0
    line = next(ln for ln in capsys.readouterr().out.splitlines() if "aligned by" in ln)
    assert "real time = twin time - 123.457 s" in line


def _cmp(offset: float, real_start: float, twin_start: float) -> dict:
    return {"time_offset_s": offset, "alignment": "yaw_rate",
            "real": {"span_s": [real_start, real_start + 40.0]}, "twin": {"span_s": [twin_start, twin_start + 40.0]}}


@pytest.mark.parametrize("c, text", [
    (_cmp(-123.4567, START_S, START_S + 123.4567), "real time = twin time - 123.457 s; from the test start the twin "
                                                   "runs in step with the real log"),
    (_cmp(5.25, 10.0, 4.75), "real time = twin time + 5.250 s; from the test start the twin runs in step"),
    (_cmp(START_S + 6.0 - 6.02 - 0.04, START_S + 6.0, 6.02), "real clock epoch, twin clock from zero; from the test start "
                                                      "the twin runs 0.040 s behind the real log"),
    (_cmp(-START_S + 0.012, 0.0, START_S), "real clock from zero, twin clock epoch; from the test start the twin runs "
                                           "0.012 s ahead of the real log"),
    (_cmp(-1e9 + 0.3, START_S, START_S + 1e9), "the clocks are 11574.1 days apart; from the test start the twin runs "
                                               "0.300 s ahead"),
])
def test_alignment_text_names_the_clocks(c, text):
    from gtrac_id.analysis.comparison import alignment_text

    got = alignment_text(c)
    assert got.startswith("aligned by yaw_rate: " + text)
    assert "+ -" not in got and not re.search(r"\d{7,}", got)


def test_compare_acceleration_between_clocks(sim_dir, tmp_path):
    real = sim_log(sim_dir, "acceleration", params="real")
    twin = sim_log(sim_dir, "acceleration", seed=2, start_s=START_S - 17.25)
    b = tmp_path / "twin.log"
    st = retime(twin.path, b, Retiming(clock="zero", jitter_s=0.002, seed=43))
    c = compare_logs(real.path, b)
    assert c["alignment"] == "speed_command_step"
    assert c["time_offset_s"] == pytest.approx(real.start_s - twin.start_s + st.source_first_s, abs=0.0025)
    assert c["heading_rmse_deg"] < 0.2


# --- replay: the twin of a re-timed real log ------------------------------------------------------

REPLAY = {"turn_35_-12": ("turn_35_-12", 3), "acceleration": ("acceleration", 4), "min_turn_radius": ("min_turn_radius", 5)}
REPLAY_GAPS = {"turn_35_-12": (24.0, 4.0), "acceleration": (12.0, 4.0), "min_turn_radius": (40.0, 6.0)}
REPLAY_DEFAULT = {"turn_35_-12": {"bursts", "drift-fast", "gap", "clock-zero", "all"}, "acceleration": {"all"}}
_REPLAY_SRC: dict = {}


def replay_source(tmp_path_factory, scenario):
    """A log made by ``gtrac-id simulate`` (the sample suite's 'real' tractor, with noise)."""
    if scenario not in _REPLAY_SRC:
        from gtrac_id.model.scenarios import get_scenario
        from gtrac_id.sim.logs import write_scenario_log
        from metrics_sim import real_params

        params = real_params()
        path = tmp_path_factory.mktemp("replay") / f"{scenario}.log"
        write_scenario_log(path, get_scenario(REPLAY[scenario][0]), params, seed=REPLAY[scenario][1], noise=True)
        data = read_log_data(path)
        t_cmd0 = data.signal(65297, "front_axle_angle_cmd_deg")[0][0]
        counts = {pgn: int((data.messages[pgn]["time_s"] >= t_cmd0).sum()) for pgn in (61449, 65296, 127250)}
        _REPLAY_SRC[scenario] = (path, read_frames(path), params, log_metrics(path, data=data), counts)
    return _REPLAY_SRC[scenario]


def replay_cases():
    out = []
    for sc in REPLAY:
        for name in ["clean"] + NAMES:
            on = SLOW or name in REPLAY_DEFAULT.get(sc, ())
            out.append(pytest.param(sc, name, id=f"{sc}-{name}",
                                    marks=() if on else (pytest.mark.skip(reason="GTRAC_ID_SLOW_TESTS=1"),)))
    return out


@pytest.mark.parametrize("scenario, name", replay_cases())
def test_the_replayed_twin_of_a_retimed_log_reproduces_it(tmp_path_factory, tmp_path, scenario, name):
    from gtrac_id.sim.logs import write_replay_log

    src, frames, params, clean, counts = replay_source(tmp_path_factory, scenario)
    if name == "clean":
        real = src
    else:
        r, suffix = perturbations(REPLAY_GAPS[scenario])[name]
        real = tmp_path / f"real{suffix}"
        retime(frames, real, r)
    # candump: python-can's BLF writer cannot keep a clock from zero (it writes no start
    # time before 1990 and counts from the first frame's millisecond: test_retiming.py)
    twin = tmp_path / "twin.log"
    write_replay_log(twin, real, params)
    dt = read_log_data(twin)
    er, et = log_metrics(real), log_metrics(twin, data=dt)
    # phase-locked through every perturbation: each message at the real one's period, so
    # as many samples as the real tractor sent (the logger's losses and gaps included)
    for pgn, n in counts.items():
        assert abs(dt.messages[pgn]["time_s"].size - n) <= 2, pgn
    assert et["test"] == er["test"] == clean["test"] and et["tests_found"] == er["tests_found"] == 1
    if er["test"] == "acceleration":
        # the twin's first full-throttle frame is the real one's (not the next period's)
        assert abs(et["window_s"][0] - er["window_s"][0]) < 0.01
        for key in ("time_to_90pct_top_speed_s", "wheel_time_to_90pct_top_speed_s"):
            assert abs(et[key] - er[key]) < 0.05
        assert abs(et["top_speed_mps"] - er["top_speed_mps"]) < 0.03
        assert abs(et["engine_speed_final_rpm"] - er["engine_speed_final_rpm"]) < 2.0
    else:
        for axle in ("front", "rear"):
            assert abs(et[f"{axle}_axle_angle_mean_deg"] - er[f"{axle}_axle_angle_mean_deg"]) < 0.01
        assert abs(et["turn_radius_m"] - er["turn_radius_m"]) < _radius_tol(er["turn_radius_m"])
    # the twin keeps the real log's clock: its window is the real one's, to a frame (the
    # order of a cycle's two commands, which jitter may swap, decides the last one), or
    # 200 ppm of two circles (the twin turns at the tractor's rate on the logger's clock)
    assert np.abs(np.subtract(et["window_s"], er["window_s"])).max() < 0.025


def test_the_replay_holds_the_commands_through_a_logger_gap(tmp_path_factory, tmp_path):
    """The tractor got the commands the logger lost: the twin is driven on through the
    gap with the last logged command (exact here, the commands being constant), and its
    own bus has every message in it."""
    from gtrac_id.sim.logs import replay_commands, write_replay_log

    src, frames, params, _, _ = replay_source(tmp_path_factory, "turn_35_-12")
    real = tmp_path / "real.log"
    st = retime(frames, real, Retiming(gaps=((24.0, 4.0),), clock="zero"))
    cmd, _ = replay_commands(real)
    inside = (cmd["time_abs_s"] > 24.0) & (cmd["time_abs_s"] < 28.0)
    assert not inside.any()
    twin = tmp_path / "twin.log"
    write_replay_log(twin, real, params)
    t = read_log_data(twin)
    ts, front = t.signal(65297, "front_axle_angle_cmd_deg")
    gap = (ts > 24.0) & (ts < 28.0)
    assert gap.sum() == pytest.approx(4.0 / 0.02, abs=2) and np.all(front[gap] == 35.0)
    ty, yaw = t.signal(61449, "yaw_rate_dps")
    assert yaw[(ty > 24.0) & (ty < 28.0)].min() > 20.0  # still turning
    assert st.dropped_in_gaps > 0


def test_message_phase_through_bursts_with_equal_stamps():
    """Bursts of three samples stamped with the last one's time: two thirds of the spacings
    are 0 (the median too), and the schedule is still found."""
    from gtrac_id.sim.logs import message_phase

    k = np.arange(3000)
    true = 1_781_000_000.0071 + 0.02 * (1 + 50e-6) * k
    stamps = true[(k // 3) * 3 + 2]  # each burst's last sample
    assert np.median(np.diff(stamps)) == 0.0
    first, period = message_phase(stamps, 0.02)
    assert period == pytest.approx(0.02 * (1 + 50e-6), rel=2e-6)
    phase = (first - true[0] + 0.5 * period) % period - 0.5 * period  # a schedule is modulo its period
    assert abs(phase) < 1e-3
    # and the bus's own bursts (tests/retiming.py) on a periodic message among others
    from retiming import retime_frames
    from gtrac_id.can.frames import FLAG_EXTENDED, FrameChunk

    n = 9000
    t = 1_781_000_000.0 + np.sort(np.concatenate([0.0181 + 0.02 * np.arange(n // 6),
                                                  np.random.default_rng(1).uniform(0, 0.02 * n / 6, n - n // 6)]))
    ids = np.where(np.isin(t, 1_781_000_000.0 + 0.0181 + 0.02 * np.arange(n // 6)), 1, 2).astype(np.uint32)
    chunk = FrameChunk(timestamp_s=t, can_id=ids, flags=np.full(n, FLAG_EXTENDED, np.uint8), dlc=np.full(n, 8, np.uint8),
                       data=np.zeros((n, 8), np.uint8), channel=np.full(n, -1, np.int16))
    out, _ = retime_frames(chunk, Retiming(burst_max=8, drift_ppm=120.0, seed=3))
    first, period = message_phase(out.timestamp_s[out.can_id == 1], 0.02)
    assert (period / 0.02 - 1) * 1e6 == pytest.approx(120.0, abs=100.0)  # was 1-4 % off: the count slipped
    phase = (first - out.timestamp_s[0] - 0.0181 + 0.5 * period) % period - 0.5 * period
    assert 0.0 <= phase < 0.01  # late by the bursts' mean delay, within a few ms
