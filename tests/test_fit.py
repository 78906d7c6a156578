"""``gtrac-id fit`` against ground truth the tests make themselves.

Two short identification runs (about 100 s: steer steps and chirps, steady turns at
speed, a turn at the stops, a full-throttle acceleration) are simulated with known
parameters that differ from the defaults:

- *direct*: the model's outputs sampled at the bus's message rates with the encoder's
  white sensor noise (no CAN in between): the estimator alone, so the truth must lie
  within about 3 reported standard deviations, and the issue's accuracy goals hold;
- *log*: the same run written as a candump log by ``write_scenario_log`` (noise,
  quantisation, the encoder's timing) and fitted through the command line exactly as
  the acceptance benchmark calls it: the accuracy goals hold and the fixed parameters
  come back exactly, marked fixed.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from gtrac_id.cli import main
from gtrac_id.model import Params
from gtrac_id.model.scenarios import Scenario, Setpoints, chirp, commands, hold, ramp

F, R, S, A, C = ("front_axle_angle_cmd_deg", "rear_axle_angle_cmd_deg", "speed_cmd_mps", "max_accel_mps2",
                 "command_status")

#: The tractor the tests identify: every fitted parameter off its default.
TRUE = Params().replace(
    mass_kg=5450.0, yaw_inertia_kgm2=8100.0, cog_to_front_axle_m=1.38, cornering_stiffness_front_n_per_rad=72000.0,
    cornering_stiffness_rear_n_per_rad=140000.0, steer_time_constant_front_s=0.24, steer_time_constant_rear_s=0.30,
    steer_rate_limit_front_deg_s=23.0, steer_rate_limit_rear_deg_s=17.0, steer_deadband_deg=0.25,
    rolling_resistance_coeff=0.05, cvt_ratio_rate_per_s=0.009)

#: What the acceptance benchmark fixes (the defaults, which the truth shares).
FIXES = {"wheelbase_m": 2.5, "driveline_efficiency": 0.85, "rolling_radius_m": 0.74, "antenna_x_m": 1.2}

#: The issue's accuracy goals: (relative tolerance, absolute tolerance) per parameter.
GOALS = {
    "mass_kg": (0.02, None),
    "yaw_inertia_kgm2": (0.10, None),
    "cornering_stiffness_front_n_per_rad": (0.10, None),
    "cornering_stiffness_rear_n_per_rad": (0.10, None),
    "steer_time_constant_front_s": (0.05, None),
    "steer_time_constant_rear_s": (0.05, None),
    "steer_rate_limit_front_deg_s": (0.05, None),
    "steer_rate_limit_rear_deg_s": (0.05, None),
    "steer_deadband_deg": (None, 0.05),
    "rolling_resistance_coeff": (0.10, None),
    "cog_to_front_axle_m": (None, 0.05),
}


def scenario() -> Scenario:
    """About 100 s that excite every parameter the goals name.

    Steering changes are fast ramps (0.3-0.5 s, beyond the rate limits) and chirps.
    MaxAcceleration values are ones the bus carries exactly (0.5 and 1.0 m/s^2, or no
    limit).
    """
    segs = [
        hold(C, 0, 98, 1),
        hold(S, 0, 1, 0.0), hold(A, 0, 1, 1.0),
        hold(S, 1, 30, 2.0), hold(A, 1, 30, 1.0),
        hold(S, 30, 50, 3.5), hold(A, 30, 50, None),
        hold(S, 50, 62, 3.0), hold(A, 50, 62, 0.5),
        hold(S, 62, 76, 1.5), hold(A, 62, 76, 0.5),
        hold(S, 76, 90, 8.0), hold(A, 76, 90, None),
        hold(S, 90, 98, 0.0), hold(A, 90, 98, 1.0),
        ramp(F, 4, 4.3, 10.0), ramp(F, 6.7, 7, 0.0), ramp(R, 8, 8.3, 6.0), ramp(R, 10.7, 11, 0.0),
        chirp(F, 12, 22, 5.0, 0.1, 1.5, centre=0.0), chirp(R, 23, 29, 4.0, 0.1, 1.5, centre=0.0),
        ramp(F, 32, 32.3, -8.0), ramp(F, 34.7, 35, 0.0),
        chirp(F, 36, 43, 4.0, 0.2, 1.2, centre=0.0), chirp(R, 36, 43, -3.0, 0.2, 1.2, centre=0.0),
        ramp(F, 44, 44.5, 15.0), ramp(F, 49.5, 51, -12.0), ramp(R, 50, 51, 4.0),
        ramp(F, 61, 63, 0.0), ramp(R, 61, 63, 0.0), ramp(F, 63, 64, 45.0), ramp(R, 63, 64, -45.0),
        ramp(F, 73, 75, 0.0), ramp(R, 73, 75, 0.0),
    ]
    return Scenario("fit_test", "short identification run of the fit tests", "identification", Setpoints(), 98.0,
                    tuple(segs))


#: Message periods of the channels (s): the bus's (can-interface.md).
PERIODS = {"ground_speed_mps": 0.1, "wheel_speed_mps": 0.1, "x_m": 0.1, "y_m": 0.1, "heading_deg": 0.1,
           "course_deg": 0.1, "sog_mps": 0.1}


def direct_experiment(params: Params, seed: int):
    """The scenario simulated with ``params``, its outputs sampled at the message rates
    with the encoder's sensor noise, commands exact: an experiment without CAN."""
    from gtrac_id.bus.encode_channels import ChannelNoise
    from gtrac_id.ident.experiments import FIT_CHANNELS, experiment_from_run
    from gtrac_id.sim.logs import bus_quantised_commands, simulate_scenario

    sc = scenario()
    run = simulate_scenario(sc, params)
    cmd = commands(sc)
    rng = np.random.default_rng(seed)
    noise = ChannelNoise()
    chans = {}
    t = run["time_s"]
    for i, name in enumerate(FIT_CHANNELS):
        ts = np.arange(0.0103 + 0.001 * i, t[-1], PERIODS.get(name, 0.02))
        v = run[name]
        if name in ("heading_deg", "course_deg"):
            v = np.unwrap(v, period=360.0)
        y = np.interp(ts, t, v) + rng.normal(0.0, noise.std(name), ts.size)
        chans[name] = (ts, np.mod(y, 360.0) if name in ("heading_deg", "course_deg") else y)
    # the commands as the bus carries them: each SteerCommand the command in force when
    # it is sent, each cycle's SpeedCommand 1 ms after it (the tractor acts on each from
    # its message: simulation.applied_commands); times from the first SteerCommand
    from gtrac_id.bus.encode_channels import sample_times

    quantised = bus_quantised_commands(cmd)
    t_steer = sample_times(65297, 0.0, float(t[-1]))
    t_speed = sample_times(65298, 0.0, float(t[-1]))
    offset = float(np.median(t_speed[: t_steer.size] - t_steer[: t_speed.size]))

    def held(times, name):
        k = np.clip(np.searchsorted(cmd["time_s"], times + 1e-9, side="right") - 1, 0, None)
        return quantised[name][k]

    cmds = {"time_s": t_steer - t_steer[0], F: held(t_steer, F), R: held(t_steer, R),
            S: held(t_steer + offset, S), A: held(t_steer + offset, A)}
    chans = {k: (ts - t_steer[0], y) for k, (ts, y) in chans.items()}
    return experiment_from_run("direct", chans, cmds, reference_torque_nm=540.0, speed_cmd_offset_s=offset)


#: The whole fits (10-30 s each): with the slow tests (``GTRAC_ID_SLOW_TESTS=1``, which
#: ``.ci/run`` sets), so that the README's test command keeps within its minutes; the
#: steering stage, the CLI's errors and the fit's plumbing stay in the quick tests.
slow = pytest.mark.skipif(os.environ.get("GTRAC_ID_SLOW_TESTS") != "1",
                          reason="a whole fit takes 10-30 s: set GTRAC_ID_SLOW_TESTS=1")


def _check_goals(values: dict, tag: str) -> None:
    for name, (rel, ab) in GOALS.items():
        v, t = values[name], getattr(TRUE, name)
        if rel is not None:
            assert abs(v - t) <= rel * abs(t), f"{tag}: {name} = {v:.6g}, true {t:.6g} (goal {100 * rel:g} %)"
        else:
            assert abs(v - t) <= ab, f"{tag}: {name} = {v:.6g}, true {t:.6g} (goal {ab:g})"


@pytest.fixture(scope="module")
def direct_fit():
    from gtrac_id.ident import FitOptions, fit

    exp = direct_experiment(TRUE, seed=11)
    return fit([exp], FitOptions(fixed=dict(FIXES), progress=False))


@slow
def test_direct_fit_meets_the_accuracy_goals(direct_fit):
    _check_goals({n: getattr(direct_fit.params, n) for n in GOALS}, "direct")


@slow
def test_direct_fit_truth_lies_within_about_three_std(direct_fit):
    r = direct_fit
    z = {}
    for n in r.names:
        s = r.std[n]
        if s:
            z[n] = (getattr(r.params, n) - getattr(TRUE, n)) / s
    assert len(z) >= 14, z
    bad = {n: round(v, 1) for n, v in z.items() if abs(v) > 3.5}
    assert not bad, f"truth outside 3.5 std: {bad}"
    # and the uncertainty is not inflated either: most deviations are within 2 std
    assert np.mean(np.abs(list(z.values())) < 2.0) >= 0.6, z
    assert 0.7 < r.solver["residual_variance"] < 1.3


@slow
def test_direct_fit_estimates_no_command_delay(direct_fit):
    # the simulated tractor acts on each command from its next 1 ms step: 0.9 ms after it
    assert abs(direct_fit.solver["command_delay_s"] - 0.0009) < 0.0005


@slow
def test_friction_coefficient_is_reported_unidentifiable_and_held(direct_fit):
    r = direct_fit
    assert "tyre_friction_coeff" in r.identifiability["held"]
    assert r.std["tyre_friction_coeff"] is None and r.fixed["tyre_friction_coeff"]
    assert r.params.tyre_friction_coeff == Params().tyre_friction_coeff
    assert any("tyre_friction_coeff" in w and "not identifiable" in w for w in r.warnings)
    doc = r.document()
    assert doc["parameters"]["tyre_friction_coeff"]["std"] is None
    assert "tyre_friction_coeff" not in doc["correlation"]["names"]


@slow
def test_mass_scale_without_the_efficiency_is_named_and_held():
    """With the driveline efficiency free, mass, inertia, stiffnesses and efficiency can be
    scaled together without changing a single output: the fit must say so, hold one
    (the efficiency) at its prior and still return the rest consistently."""
    from gtrac_id.ident import FitOptions, fit

    exp = direct_experiment(TRUE, seed=5)
    free = ("mass_kg", "yaw_inertia_kgm2", "cornering_stiffness_front_n_per_rad", "cornering_stiffness_rear_n_per_rad",
            "driveline_efficiency", "engine_torque_scale", "rolling_resistance_coeff")
    r = fit([exp], FitOptions(free=free, initial=TRUE.replace(mass_kg=5000.0), stages=("joint",), progress=False))
    # (the engine's torque scale too: the vehicle is fitted on the bus's torque, and this
    # run never loads the engine to its full-load curve, which is all the scale sets)
    assert set(r.identifiability["held"]) == {"driveline_efficiency", "engine_torque_scale"}
    assert r.status["engine_torque_scale"] == "held" and r.status["driveline_efficiency"] == "held"
    combo = r.identifiability["directions"][0]["parameters"]
    assert {"mass_kg", "driveline_efficiency", "yaw_inertia_kgm2"} <= set(combo)
    assert r.std["driveline_efficiency"] is None and r.fixed["driveline_efficiency"]
    assert abs(r.params.mass_kg - TRUE.mass_kg) < 0.005 * TRUE.mass_kg  # the efficiency's prior is the truth here


def test_identifiability_names_a_null_direction():
    from gtrac_id.ident.uncertainty import Covariance, identifiability

    # a and b only as a sum: huge variance along (1, -1), c well determined
    v = np.array([[1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) / np.sqrt([2.0, 2.0, 1.0])[:, None]
    C = v.T @ np.diag([1e4, 1e-6, 1e-6]) @ v
    cov = Covariance(("mass_kg", "driveline_efficiency", "engine_inertia_kgm2"), C, 1.0, 100)
    idf = identifiability(cov, [1.0, 1.0, 1.0], [1.0, 1.0, 1.0])
    assert idf.held == ("driveline_efficiency",)
    assert set(idf.directions[0]["parameters"]) == {"mass_kg", "driveline_efficiency"}
    assert idf.singular_values[-1] < 0.02


# --- through the command line, on a simulated log ---------------------------------------------


@pytest.fixture(scope="module")
def log_fit(tmp_path_factory):
    from gtrac_id.sim.logs import write_scenario_log

    d = tmp_path_factory.mktemp("fitlogs")
    write_scenario_log(d / "logs" / "run.log.gz", scenario(), TRUE, noise=True, seed=3, drop_fraction=0.002)
    out = d / "params.json"
    argv = ["fit", str(d / "logs"), "-o", str(out), "-q"]
    for k, v in FIXES.items():
        argv += ["--fix", f"{k}={v!r}"]
    assert main(argv) == 0
    return json.loads(out.read_text())


@slow
def test_cli_contract_writes_every_parameter_with_fixed_values_exact(log_fit):
    from gtrac_id.model.params import PARAM_INFO, PARAM_NAMES, parse_params_document

    doc = log_fit
    assert doc["schema"] == "gtrac-id/params/1" and doc["model"] == "dynamic-linear"
    assert list(doc["parameters"]) == list(PARAM_NAMES)
    for name, entry in doc["parameters"].items():
        assert set(entry) == {"value", "std", "unit", "fixed", "status"} and entry["unit"] == PARAM_INFO[name].unit
        # its status beside every value: a std exactly where it was fitted by a converged solve
        assert (entry["status"] == "fitted") == (not entry["fixed"]) == (entry["std"] is not None), (name, entry)
    for name, value in FIXES.items():
        assert doc["parameters"][name]["value"] == value and doc["parameters"][name]["fixed"] is True
        assert doc["parameters"][name]["std"] is None
    parse_params_document(doc)  # the file reads back through the project's own reader
    fitted = [n for n, e in doc["parameters"].items() if not e["fixed"]]
    assert all(doc["parameters"][n]["std"] > 0 for n in fitted)
    corr = np.array(doc["correlation"]["matrix"])
    assert doc["correlation"]["names"] and corr.shape == (len(doc["correlation"]["names"]),) * 2
    assert np.allclose(corr, corr.T) and np.allclose(np.diag(corr), 1.0) and np.all(np.abs(corr) <= 1.0)
    fit = doc["fit"]
    assert fit["solver"] == "ipopt" and fit["iterations"] > 0 and fit["seconds"] > 0
    assert len(fit["logs"]) == 1 and set(fit["per_log"]) == set(fit["logs"])


@slow
def test_log_fit_meets_the_accuracy_goals(log_fit):
    _check_goals({n: e["value"] for n, e in log_fit["parameters"].items()}, "log")


@slow
def test_log_fit_truth_lies_within_about_three_std(log_fit):
    """Through the bus too the reported uncertainty covers the truth: the noise-free
    DriveSpeedRatio's rounding (a bias over each hold, not noise) is in the covariance
    and the command delay's uncertainty is part of the vehicle parameters'."""
    z = {n: (e["value"] - getattr(TRUE, n)) / e["std"] for n, e in log_fit["parameters"].items() if e["std"]}
    assert len(z) >= 14, z
    bad = {n: round(v, 1) for n, v in z.items() if abs(v) > 3.5}
    assert not bad, f"truth outside 3.5 std: {bad}"
    assert np.mean(np.abs(list(z.values())) < 2.0) >= 0.6, z


@slow
def test_log_fit_residuals_are_at_the_noise_level(log_fit):
    from gtrac_id.bus.encode_channels import ChannelNoise

    noise = ChannelNoise()
    rmse = log_fit["fit"]["rmse"]
    for name in ("yaw_rate_dps", "ay_mps2", "front_axle_angle_deg", "ground_speed_mps"):
        assert rmse[name] < 1.3 * noise.std(name), (name, rmse[name])
    # the engine speed follows the bus's torque, whose 1 % steps and noise drive it as
    # process noise the model cannot see
    assert rmse["engine_speed_rpm"] < 1.5 * noise.std("engine_speed_rpm"), rmse["engine_speed_rpm"]
    # the simulated tractor acts on each command from the 1 ms step after its message:
    # the fit finds those 0.9 ms
    assert abs(log_fit["fit"]["command_delay_s"] - 0.0009) < 0.0005


# --- the same run as a real logger writes it ----------------------------------------------------

#: Every perturbation of a real logger at once (issue 17): +-2 ms of jitter, bursts of up
#: to 8 frames with one stamp, a clock 200 ppm fast and from zero, 2 % of the frames lost
#: in runs of up to 10, a 3 s overflow, 1 ms ticks (PCAN-View TRC 1.1).
LOGGER = dict(jitter_s=0.002, burst_max=8, drift_ppm=200.0, drop_fraction=0.02, drop_run=10, gaps=((60.0, 3.0),),
              quantum_s=0.001, clock="zero", seed=5)


@pytest.fixture(scope="module")
def retimed_fit(tmp_path_factory):
    from retiming import Retiming, retime

    from gtrac_id.sim.logs import write_scenario_log

    d = tmp_path_factory.mktemp("retimed")
    clean = d / "clean.log"
    write_scenario_log(clean, scenario(), TRUE, noise=True, seed=3)
    (d / "logs").mkdir()
    stats = retime(clean, d / "logs" / "run.log", Retiming(**LOGGER))
    out = d / "params.json"
    argv = ["fit", str(d / "logs"), "-o", str(out), "-q"]
    for k, v in FIXES.items():
        argv += ["--fix", f"{k}={v!r}"]
    assert main(argv) == 0
    return {"doc": json.loads(out.read_text()), "stats": stats, "log": d / "logs" / "run.log"}


@slow
def test_a_fit_of_a_real_logger_s_log_meets_the_accuracy_goals(retimed_fit):
    """The fit takes each command at its logged time and never bridges the overflow: the
    same goals as on the log of a perfect clock, every solve converged."""
    doc = retimed_fit["doc"]
    assert all(s["success"] for s in doc["fit"]["stages"]), doc["fit"]["stages"]
    _check_goals({n: e["value"] for n, e in doc["parameters"].items()}, "re-timed")
    assert any("the fit does not bridge it" in w for w in doc["fit"]["warnings"]), doc["fit"]["warnings"]
    # the logger's jitter, drift and bursts are no command delay: it stays that of the
    # simulated tractor (0.9 ms) within the jitter's own spread
    assert abs(doc["fit"]["command_delay_s"] - 0.0009) < 0.001, doc["fit"]["command_delay_s"]


@slow
def test_a_real_logger_s_log_is_counted_to_the_frame(retimed_fit):
    from gtrac_id.decoding.pipeline import decode

    _, summary = decode(retimed_fit["log"])
    assert summary["frames"] == retimed_fit["stats"].frames_written and summary["malformed_records"] == 0


# --- bad input ------------------------------------------------------------------------------------


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


def test_missing_path_is_one_line(tmp_path, capsys):
    assert main(["fit", str(tmp_path / "nope.log")]) == 2
    assert "nope.log" in _one_line_error(capsys)


def test_folder_without_logs_is_one_line(tmp_path, capsys):
    assert main(["fit", str(tmp_path)]) == 2
    assert "holds no log" in _one_line_error(capsys)


def test_log_without_commands_is_one_line(tmp_path, capsys):
    log = tmp_path / "engine_only.log"
    log.write_text("".join(f"({1.0 + 0.02 * i:.6f}) can0 0CF00400#F07D7D2028000F7D\n" for i in range(200)))
    assert main(["fit", str(log), "-o", str(tmp_path / "p.json")]) == 2
    line = _one_line_error(capsys)
    assert "engine_only.log" in line and "SteerCommand" in line
    assert not (tmp_path / "p.json").exists()


def test_a_log_too_short_or_standing_still_is_one_line_naming_it(tmp_path, capsys):
    """Checked before fitting: a log of a second of commands is too short (the line says
    how long is needed); a tractor that never moves cannot give the vehicle."""
    from gtrac_id.model.scenarios import Scenario, Setpoints, hold
    from gtrac_id.sim.logs import write_scenario_log

    short = tmp_path / "short.log"
    write_scenario_log(short, Scenario("s", "", "other", Setpoints(), 1.0, (hold(S, 0, 1, 1.0),)), TRUE)
    assert main(["fit", str(short), "-o", str(tmp_path / "p.json")]) == 2
    line = _one_line_error(capsys)
    assert "short.log" in line and "too short to fit" in line and "at least 2 s" in line
    still = tmp_path / "still.log"
    write_scenario_log(still, Scenario("t", "", "other", Setpoints(), 20.0,
                                       (hold(S, 0, 20, 0.0), ramp(F, 2, 3, 10.0))), TRUE)
    assert main(["fit", str(still), "-o", str(tmp_path / "p.json")]) == 2
    line = _one_line_error(capsys)
    assert "moves faster than 0.8 m/s" in line and "--stages steering" in line
    assert not (tmp_path / "p.json").exists()
    # the steering alone it can give, and says why the vehicle is not in it
    assert main(["fit", str(still), "-o", str(tmp_path / "p.json"), "--stages", "steering", "-q"]) == 0
    assert "never moves faster than 0.8 m/s" in capsys.readouterr().err


def test_without_gnss_and_ec1_the_lever_arm_and_the_mass_are_held_not_guessed():
    """No GNSS: the antenna offsets cannot be seen and are held, never given a confident
    std; no EC1: the engine torque is not known in Nm, so the mass is held."""
    from gtrac_id.ident import FitOptions, fit

    exp = direct_experiment(TRUE, seed=11)
    for name in ("x_m", "y_m", "course_deg", "sog_mps", "engine_torque_pct"):
        del exp.channels[name]
    # (decided before any vehicle stage: the steering stage alone shows it)
    r = fit([exp], FitOptions(fixed={k: v for k, v in FIXES.items() if k != "antenna_x_m"}, progress=False,
                              stages=("steering",)))
    for name in ("antenna_x_m", "antenna_y_m", "mass_kg"):
        assert r.status[name] == "held" and r.std[name] is None, (name, r.status[name], r.std[name])
    assert any("no log has GNSS" in w and "antenna_x_m" in w for w in r.warnings), r.warnings
    assert any("torque in Nm" in w and "mass_kg" in w for w in r.warnings), r.warnings


@pytest.mark.parametrize("args, expect", [
    (["--fix", "mass=5000"], "unknown parameter 'mass'"),
    (["--fix", "mass_kg=abc"], "not a number"),
    (["--fix", "mass_kg=1e9"], "outside"),
    (["--prior", "mass_kg=5000"], "MEAN:STD"),
    (["--free", "nonsense"], "unknown parameter 'nonsense'"),
    (["-o", "out.txt"], ".json"),
    (["--stages", "steering,wobble"], "unknown stage"),
])
def test_bad_options_are_one_line(tmp_path, capsys, args, expect):
    log = tmp_path / "x.log"
    log.write_text("(1.000000) can0 0CF00400#F07D7D2028000F7D\n")
    assert main(["fit", str(log), *args]) == 2
    assert expect in _one_line_error(capsys)


def test_manifest_without_real_logs_is_one_line(tmp_path, capsys):
    (tmp_path / "a.log").write_text("(1.000000) can0 0CF00400#F07D7D2028000F7D\n")
    (tmp_path / "manifest.yaml").write_text("schema: gtrac-id/manifest/1\nlogs:\n- {log: a.log, kind: twin}\n")
    assert main(["fit", str(tmp_path)]) == 2
    assert "no log of kind 'real'" in _one_line_error(capsys)


@slow
def test_validation_simulates_held_out_logs(direct_fit):
    """Cross-validation: a fresh run (another noise draw) simulated open loop with the
    fitted parameters matches its measurements at the noise level; the defaults do not."""
    from gtrac_id.bus.encode_channels import ChannelNoise
    from gtrac_id.ident import validate

    held_out = direct_experiment(TRUE, seed=23)
    fitted = validate([held_out], direct_fit.params)["direct"]["rmse"]
    default = validate([held_out], Params())["direct"]["rmse"]
    noise = ChannelNoise()
    for name in ("yaw_rate_dps", "front_axle_angle_deg", "engine_speed_rpm"):
        assert fitted[name] < 1.5 * noise.std(name), (name, fitted[name])
        assert default[name] > 2.0 * fitted[name], (name, default[name], fitted[name])


@slow
def test_kinematic_model_fit_recovers_its_parameters():
    """``--model kinematic``: a run simulated with the kinematic model (no tyres, no yaw
    inertia) gives back its steering and powertrain parameters, the truth within 3 std."""
    import gtrac_id.sim.logs as simulation
    from gtrac_id.ident import FitOptions, fit

    def kinematic_run(sc, params, **kw):
        return simulate_kinematic(sc, params, model="kinematic", **kw)

    simulate_kinematic = simulation.simulate_scenario
    simulation.simulate_scenario = kinematic_run
    try:
        exp = direct_experiment(TRUE, seed=11)
    finally:
        simulation.simulate_scenario = simulate_kinematic
    r = fit([exp], FitOptions(model="kinematic", fixed=dict(FIXES), progress=False))
    assert "yaw_inertia_kgm2" not in r.names and "cornering_stiffness_front_n_per_rad" not in r.names
    assert {"mass_kg", "steer_time_constant_front_s", "steer_rate_limit_rear_deg_s", "steer_deadband_deg",
            "rolling_resistance_coeff"} <= set(r.names)
    for n in r.names:
        if n == "engine_torque_scale":
            # the scale absorbs the error of the engine map identified from the same log
            # (a set speed an rpm off), which its std does not carry: within 1 %
            assert abs(r.params.engine_torque_scale - 1.0) < 0.01, r.params.engine_torque_scale
            continue
        assert abs(getattr(r.params, n) - getattr(TRUE, n)) <= 3.0 * r.std[n], (n, getattr(r.params, n), r.std[n])
    assert abs(r.params.mass_kg / TRUE.mass_kg - 1) < 0.02


def test_commands_the_logger_lost_are_interpolated_and_long_gaps_cut():
    """A stretch of up to 0.25 s without a SteerCommand (a logger drop: the tractor got
    them) takes the ramp's values from its neighbours; the speed command is held; a
    longer stretch is a gap the fit does not bridge.  Each command acts from its logged
    time: a frame stamped 0.3 ms late moves 0.3/20 of its cell to the previous command."""
    from gtrac_id.ident.experiments import COMMAND_GAP_S, grid_commands

    period = 0.02
    k = np.arange(400)
    late = np.where(k % 7 == 3, 0.0003, 0.0)  # bus jitter: every 7th frame 0.3 ms late
    t = k * period + late
    front = 0.5 * k * period  # a 0.5 deg/s ramp
    rear = -0.25 * k * period
    speed = np.where(k < 100, 1.0, 2.0)
    keep = np.ones(k.size, bool)
    keep[[40]] = False  # one lost
    keep[[60, 61]] = False  # two lost
    keep[120:130] = False  # ten in a row (0.22 s): still the logger's
    keep[100] = False  # the speed step's frame: held at the old speed
    keep[200:215] = False  # 0.32 s: a gap
    cmd = {"time_s": t[keep], "front_axle_angle_cmd_deg": front[keep], "rear_axle_angle_cmd_deg": rear[keep],
           "speed_cmd_mps": speed[keep], "max_accel_mps2": np.full(keep.sum(), np.inf)}
    g = grid_commands(cmd, 1.0, "test")
    assert g.t.size == k.size and g.period_s == pytest.approx(period)
    assert COMMAND_GAP_S == 0.25 and g.gaps == (pytest.approx((t[199], t[215])),)
    # what the log holds, each from its own time: the cell's mean of the hold
    step = 0.5 * period  # the ramp's step per command, deg
    expect = front - step * late / period
    ok = keep & (k < 199)
    assert np.abs(g.u[ok, 0] - expect[ok]).max() < 1e-12
    for i in [40, 60, 61, *range(120, 130)]:
        # interpolated on the ramp, up to the jitter of the neighbours' times
        assert abs(g.u[i, 0] - front[i]) < 0.5 * 0.0006 + 1e-12, (i, g.u[i, 0], front[i])
        assert abs(g.u[i, 1] - rear[i]) < 0.25 * 0.0006 + 1e-12
    # the speed command held, not interpolated: 1 over cell 100; cell 101's frame came 0.3 ms late
    assert g.u[100, 2] == 1.0 and g.u[101, 2] == pytest.approx(2.0 - 0.3 / 20) and g.u[102, 2] == 2.0


def test_mixed_command_rates_share_one_grid_and_drift_is_the_log_s_own_time():
    """Logs with 10, 20, 50 and 100 ms command periods and a logger clock 200 ppm fast all
    give inputs on the one 20 ms grid whose cell means are the commands' hold."""
    from gtrac_id.ident.experiments import GRID_STEP_S, grid_commands

    for period in (0.01, 0.02, 0.05, 0.1):
        t = np.arange(0.0, 30.0, period) * (1 + 200e-6)
        front = np.sin(0.5 * t)
        cmd = {"time_s": t, "front_axle_angle_cmd_deg": front, "rear_axle_angle_cmd_deg": -front,
               "speed_cmd_mps": np.full(t.size, 2.0), "max_accel_mps2": np.full(t.size, np.nan)}
        g = grid_commands(cmd, 2.0, "test")
        assert g.period_s == pytest.approx(period * (1 + 200e-6)) and not g.gaps
        assert np.allclose(np.diff(g.t), GRID_STEP_S)
        # the hold's mean over each cell, from a fine evaluation of the hold itself
        fine = np.arange(0.0, g.t[-1] + GRID_STEP_S, 1e-5) + 0.5e-5
        held = front[np.clip(np.searchsorted(t, fine, side="right") - 1, 0, t.size - 1)]
        mean = held[: (fine.size // 2000) * 2000].reshape(-1, 2000).mean(axis=1)
        n = min(mean.size, g.t.size)
        assert np.abs(g.u[:n, 0] - mean[:n]).max() < 2e-3 * period / 0.02 + 1e-6, period


def test_a_fit_that_does_not_converge_says_so():
    """A solve cut off by its iteration limit is reported, never passed off as an optimum."""
    from gtrac_id.ident import FitOptions, fit

    r = fit([direct_experiment(TRUE, seed=11)], FitOptions(stages=("steering",), progress=False, max_iter=2))
    assert not r.solver["stages"][-1]["success"]
    assert any("without converging" in w and "--max-iter" in w for w in r.warnings), r.warnings


def test_every_ipopt_iteration_is_reported_to_on_iteration():
    """FitOptions.on_iteration sees each solve's iterations from its start point (0) on,
    one at a time, with a finite objective; the stage's last solve as many as it reports."""
    from gtrac_id.ident import FitOptions, fit

    calls: list[tuple[int, float]] = []
    r = fit([str(Path(__file__).resolve().parents[1] / "logs" / "real" / "turn_20_0.asc.gz")],
            FitOptions(stages=("steering",), progress=False, on_iteration=lambda k, f: calls.append((k, f))))
    starts = [i for i, (k, _) in enumerate(calls) if k == 0]
    assert starts and starts[0] == 0
    runs = [calls[a:b] for a, b in zip(starts, starts[1:] + [len(calls)])]
    assert all([k for k, _ in run] == list(range(len(run))) for run in runs)
    assert all(np.isfinite(f) for _, f in calls)
    assert len(runs[-1]) - 1 == r.solver["stages"][-1]["iterations"]
