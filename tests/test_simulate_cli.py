"""``gtrac-id simulate`` through the real entry point: scenario -> model -> bus -> decode."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from gtrac_id.model.scenarios import kinematic_radius_m

REPO = Path(__file__).resolve().parents[1]


def run_cli(*args: str) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("gtrac-id")
    cmd = [str(exe)] if exe.exists() else [sys.executable, str(REPO / "cli.py")]
    return subprocess.run(cmd + list(args), capture_output=True, text=True, timeout=300, cwd=REPO)


def test_list_scenarios_names_the_seven_tests_and_identification():
    r = run_cli("simulate", "--list-scenarios")
    assert r.returncode == 0, r.stderr
    names = [line.split()[0] for line in r.stdout.splitlines()]
    assert names == ["turn_10_10", "turn_20_0", "turn_35_0", "turn_20_-6", "turn_35_-12",
                     "min_turn_radius", "acceleration", "identification"]


def test_simulated_turn_decodes_back_through_the_same_dbc(tmp_path):
    log = tmp_path / "turn.blf"
    r = run_cli("simulate", "--scenario", "turn_35_-12", "-o", str(log), "--model", "kinematic")
    assert r.returncode == 0, r.stderr
    out, sj = tmp_path / "t.parquet", tmp_path / "s.json"
    r = run_cli("decode", str(log), "-o", str(out), "--summary-json", str(sj), "-q")
    assert r.returncode == 0, r.stderr
    s = json.loads(sj.read_text())
    assert s["malformed_records"] == 0 and s["unknown_frames"] == 0
    assert {n["address"] for n in s["nodes"]} == {0x00, 0x03, 0x13, 0x1C, 0xF0, 0x80}
    health = {(m["pgn"], m["source_address"]): m for m in s["messages"]}
    assert health[(65297, 0x80)]["checksum_failures"] == 0 and health[(65297, 0x80)]["counter_jumps"] == 0
    t = pd.read_parquet(out)
    cmd = t[t.pgn == 65297]
    assert (cmd.front_axle_angle_cmd_deg == 35.0).any() and (cmd.rear_axle_angle_cmd_deg == -12.0).any()
    # A coordinated left turn: positive yaw rate and curvature, and the kinematic model's
    # rear-axle path has the closed-form radius L / |tan(df) - tan(dr)| once the axles settle.
    vdc2 = t[t.pgn == 61449]
    assert vdc2.yaw_rate_dps.max() > 10.0
    gms = t[t.pgn == 44032]
    steady = gms[(gms.time_s - gms.time_s.iloc[0] > 15) & (gms.time_s - gms.time_s.iloc[0] < 35)]
    assert np.allclose(steady.curvature_per_m, 1.0 / kinematic_radius_m(35.0, -12.0), rtol=0.01)


def test_bad_scenario_and_params_are_one_line_errors(tmp_path):
    r = run_cli("simulate", "--scenario", "no_such_test", "-o", str(tmp_path / "x.log"))
    assert r.returncode == 2 and r.stderr.startswith("error: ") and len(r.stderr.strip().splitlines()) == 1
    bad = tmp_path / "p.json"
    bad.write_text(json.dumps({"schema": "gtrac-id/params/1", "parameters": {"mass_kgs": {"value": 1.0}}}))
    r = run_cli("simulate", "--scenario", "turn_20_0", "--params", str(bad), "-o", str(tmp_path / "x.log"))
    assert r.returncode == 2 and "mass_kgs" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.log").exists()


def test_replay_reproduces_a_log_made_with_the_same_parameters(tmp_path):
    real = tmp_path / "real.log"
    r = run_cli("simulate", "--scenario", "turn_20_-6", "-o", str(real), "--fix", "steer_time_constant_front_s=0.4")
    assert r.returncode == 0, r.stderr
    same, other = tmp_path / "same.log", tmp_path / "other.log"
    assert run_cli("simulate", "--replay", str(real), "-o", str(same), "--fix", "steer_time_constant_front_s=0.4").returncode == 0
    assert run_cli("simulate", "--replay", str(real), "-o", str(other), "--fix", "wheelbase_m=3.0").returncode == 0
    from gtrac_id.decoding.pipeline import decode

    a, sa = decode(real)
    b, sb = decode(same)
    c, _ = decode(other)
    # The twin keeps the real log's time base.
    assert abs(sb["time_span_s"]["start"] - sa["time_span_s"]["start"]) < 0.05
    assert abs(sb["time_span_s"]["duration"] - sa["time_span_s"]["duration"]) < 0.05

    def steady_mean(t, channel, pgn):
        rows = t[t.pgn == pgn]
        rel = rows.time_s - rows.time_s.iloc[0]
        return rows[channel][(rel > 20) & (rel < 60)].mean()

    for ch, pgn in (("front_axle_angle_deg", 65296), ("rear_axle_angle_deg", 65296), ("yaw_rate_dps", 61449)):
        assert abs(steady_mean(a, ch, pgn) - steady_mean(b, ch, pgn)) < 0.02, ch
    # A longer wheelbase turns the same commands into a slower yaw rate.
    assert steady_mean(c, "yaw_rate_dps", 61449) < 0.9 * steady_mean(a, "yaw_rate_dps", 61449)


def test_stepped_transmission_shifts_through_its_gears_on_the_bus(tmp_path):
    from gtrac_id.can.dbc import load_database
    from gtrac_id.can.io import read_log
    from gtrac_id.can.stream import LogDecoder
    from gtrac_id.model.powertrain import GEAR_RATIOS, gear_of_ratio

    log = tmp_path / "acc.log"
    r = run_cli("simulate", "--scenario", "acceleration", "--transmission", "stepped", "-o", str(log))
    assert r.returncode == 0, r.stderr
    dec = LogDecoder(load_database())
    gear, ratio = [], []
    for chunk in read_log(log):
        for ms in dec.feed(chunk):
            if ms.pgn == 65299:
                gear.append(ms.signals["CurrentGear"])
                ratio.append(ms.signals["DriveSpeedRatio"])
    gear, ratio = np.concatenate(gear), np.concatenate(ratio)
    # CurrentGear (raw 125 + gear) is the gear the ratio on the bus shows (up to the
    # ratio's quantisation, 1e-5, when it passes the midpoint of a shift), and the box
    # upshifts through all 16 gears of GEAR_RATIOS in order during full throttle.
    lo, hi = gear_of_ratio(ratio - 5e-6, GEAR_RATIOS), gear_of_ratio(ratio + 5e-6, GEAR_RATIOS)
    assert np.all((gear == lo) | (gear == hi))
    seen = [int(g) for i, g in enumerate(gear) if g > 0 and (i == 0 or g != gear[i - 1])]
    up = seen[: seen.index(max(seen)) + 1]
    assert up == sorted(up) and max(up) == len(GEAR_RATIOS)
    # The CVT default announces "no gear" (raw 251).
    cvt = tmp_path / "cvt.log"
    assert run_cli("simulate", "--scenario", "acceleration", "-o", str(cvt)).returncode == 0
    dec = LogDecoder(load_database())
    g = np.concatenate([ms.signals["CurrentGear"] for c in read_log(cvt) for ms in dec.feed(c) if ms.pgn == 65299])
    assert (g == 126).all()


# ----------------------------------------------------------------- in-process CLI tests


def _bus(path: Path, pgns: tuple[int, ...]) -> dict[int, dict[str, np.ndarray]]:
    """Decoded samples of some PGNs of a log: pgn -> {time_s, signals...}."""
    from gtrac_id.can.dbc import load_database
    from gtrac_id.can.io import read_log
    from gtrac_id.can.stream import LogDecoder

    dec = LogDecoder(load_database())
    parts: dict[int, list] = {p: [] for p in pgns}
    for chunk in read_log(path):
        for ms in dec.feed(chunk):
            if ms.pgn in parts:
                parts[ms.pgn].append({"time_s": ms.time_s, **ms.signals})
    return {p: {k: np.concatenate([it[k] for it in items]) for k in items[0]} for p, items in parts.items() if items}


def test_the_params_file_chooses_the_transmission_and_the_option_overrides_it(tmp_path, capsys):
    from gtrac_id.cli import main
    from gtrac_id.model import Params, save_params

    stepped = save_params(tmp_path / "stepped.json", Params(), model="kinematic", transmission="stepped")
    scenario = tmp_path / "pull.json"  # 12 s: standstill, then full throttle to 25 km/h
    scenario.write_text(json.dumps({
        "name": "pull", "kind": "acceleration", "duration_s": 12.0,
        "segments": [{"channel": "speed", "type": "step", "start_s": 1.0, "end_s": 12.0, "value": 7.0}]}))
    logs = {}
    for name, extra in (("file", []), ("override", ["--transmission", "cvt"])):
        logs[name] = tmp_path / f"{name}.log"
        assert main(["simulate", "--params", str(stepped), "--scenario", str(scenario), "-o", str(logs[name])] + extra) == 0
    gear = _bus(logs["file"], (65299,))[65299]["CurrentGear"]
    # the file's stepped box: CurrentGear is a gear (raw 125 + gear), upshifting past 8
    assert np.all(gear != 126) and gear.max() >= 9 and np.all(np.diff(gear[gear > 0]) >= 0)
    assert np.all(_bus(logs["override"], (65299,))[65299]["CurrentGear"] == 126)  # a CVT
    # the replay takes the file's transmission too
    twin = tmp_path / "twin.log"
    assert main(["simulate", "--params", str(stepped), "--replay", str(logs["file"]), "-o", str(twin)]) == 0
    assert _bus(twin, (65299,))[65299]["CurrentGear"].max() >= 9
    # an unknown transmission in the file: one line naming the file
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"schema": "gtrac-id/params/1", "transmission": "manual", "parameters": {}}))
    capsys.readouterr()
    assert main(["simulate", "--params", str(bad), "--scenario", str(scenario), "-o", str(tmp_path / "x.log")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "bad.json" in err and "transmission" in err and err.count("\n") == 1


def test_replay_is_phase_locked_to_the_real_log(tmp_path):
    from gtrac_id.can.encode import BUS_SCHEDULE
    from gtrac_id.cli import main

    real, twin = tmp_path / "real.log", tmp_path / "twin.blf"
    assert main(["simulate", "--scenario", "turn_35_-12", "-o", str(real), "--noise", "--seed", "4",
                 "--fix", "mass_kg=5600"]) == 0
    assert main(["simulate", "--replay", str(real), "-o", str(twin)]) == 0
    pgns = (65296, 61449, 129029, 65251)  # 20 ms, 20 ms, a fast packet at 1 s, a BAM at 5 s
    a, b = _bus(real, pgns), _bus(twin, pgns)
    t_cmd0 = _bus(real, (65297,))[65297]["time_s"][0]
    for pgn in pgns:
        ta, tb = a[pgn]["time_s"], b[pgn]["time_s"]
        # every twin sample coincides with a real one (within 0.1 ms: the encoder's
        # default schedule would put the 20 ms messages 0.9 ms and the rest 19.1 ms off),
        # and every real one from the first command (where the replay starts) on has its
        # twin sample
        for x, y in ((tb, ta), (ta[ta >= t_cmd0], tb)):
            i = np.clip(np.searchsorted(y, x), 1, y.size - 1)
            gap = np.minimum(np.abs(y[i] - x), np.abs(y[i - 1] - x))
            assert gap.max() < 1e-4, (pgn, gap.max())
        assert tb.size >= (ta >= t_cmd0).sum() - 1 and tb.size <= ta.size, pgn
        assert np.abs(np.diff(tb) - BUS_SCHEDULE[pgn].period_s).max() < 1e-5


def test_message_phase_recovers_the_schedule_through_jitter_drift_and_drops():
    from gtrac_id.sim.logs import message_phase

    rng = np.random.default_rng(7)
    period = 0.020 * (1 + 80e-6)  # a logger clock 80 ppm fast
    k = np.arange(15000)  # 5 min
    t = 1.78e9 + 0.0123 + period * k + rng.uniform(-0.002, 0.002, k.size)  # +-2 ms jitter
    keep = rng.random(k.size) > 0.05  # 5 % lost, the first one too
    keep[:3] = [False, True, True]
    first, got = message_phase(t[keep], 0.020)
    assert got == pytest.approx(period, rel=2e-6)
    # the fitted line through sample 1 (the first kept): within 0.1 ms of the truth
    assert abs(first - (1.78e9 + 0.0123 + period)) < 1e-4
    assert message_phase(np.array([5.0]), 0.1) == (5.0, 0.1)
