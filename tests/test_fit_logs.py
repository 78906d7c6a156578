"""``gtrac-id fit logs/``: the sample suite's synthetic "real" logs give back the parameters
that made them (``logs/manifest.yaml`` records them), within the issue's accuracy goals.

One slow test (the whole suite, about two minutes on a 2-core machine): the command line
exactly as the acceptance benchmark calls it, on the folder with its manifest, so only
the eight ``real`` logs are fitted.  It runs with ``GTRAC_ID_SLOW_TESTS=1`` (``.ci/run``
sets it for a second pytest run after the README's test command, which stays within its
time budget without it).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from twin_goals import check_replayed_twins

from gtrac_id.cli import main
from gtrac_id.manifest import load_manifest

REPO = Path(__file__).resolve().parents[1]
LOGS = REPO / "logs"

#: The issue's goals: relative, or absolute where the unit says so.
GOALS_REL = {"mass_kg": 0.02, "yaw_inertia_kgm2": 0.10, "cornering_stiffness_front_n_per_rad": 0.10,
             "cornering_stiffness_rear_n_per_rad": 0.10, "steer_time_constant_front_s": 0.05,
             "steer_time_constant_rear_s": 0.05, "steer_rate_limit_front_deg_s": 0.05,
             "steer_rate_limit_rear_deg_s": 0.05, "rolling_resistance_coeff": 0.10, "cvt_ratio_rate_per_s": 0.05}
GOALS_ABS = {"steer_deadband_deg": 0.05, "cog_to_front_axle_m": 0.05}


@pytest.fixture(scope="module")
def suite_fit(tmp_path_factory):
    if os.environ.get("GTRAC_ID_SLOW_TESTS") != "1":
        pytest.skip("the fit of the whole sample suite takes minutes: set GTRAC_ID_SLOW_TESTS=1")
    if not (LOGS / "manifest.yaml").is_file():
        pytest.skip("logs/ sample suite absent")
    out = tmp_path_factory.mktemp("suite") / "params.json"
    argv = ["fit", str(LOGS), "-o", str(out), "-q", "--jobs", "2",
            "--fix", "wheelbase_m=2.5", "--fix", "driveline_efficiency=0.85", "--fix", "rolling_radius_m=0.74",
            "--fix", "antenna_x_m=1.2"]
    assert main(argv) == 0
    return json.loads(out.read_text())


def test_suite_fit_uses_only_the_real_logs(suite_fit):
    logs = suite_fit["fit"]["logs"]
    assert len(logs) == 8 and all("/real/" in p.replace("\\", "/") for p in logs)


def test_suite_fit_recovers_the_true_parameters(suite_fit):
    true = load_manifest(LOGS / "manifest.yaml").true_parameters
    assert set(GOALS_REL) | set(GOALS_ABS) <= set(true)
    got = {n: e["value"] for n, e in suite_fit["parameters"].items()}
    for name, tol in GOALS_REL.items():
        assert abs(got[name] - true[name]) <= tol * abs(true[name]), (name, got[name], true[name])
    for name, tol in GOALS_ABS.items():
        assert abs(got[name] - true[name]) <= tol, (name, got[name], true[name])
    for name in ("wheelbase_m", "driveline_efficiency", "rolling_radius_m", "antenna_x_m"):
        assert suite_fit["parameters"][name]["fixed"] is True


def test_suite_fit_holds_the_friction_coefficient(suite_fit):
    # the tests never come near the friction limit: the coefficient cannot be fitted
    entry = suite_fit["parameters"]["tyre_friction_coeff"]
    assert entry["fixed"] is True and entry["std"] is None
    assert "tyre_friction_coeff" in suite_fit["fit"]["identifiability"]["held"]


def test_fitted_twin_reproduces_the_real_tests(suite_fit, tmp_path):
    """The point of it all: the fitted twin, replaying each real log's commands
    (``simulate --replay``), gives the real Table 1 means within 0.1 % or 0.01 deg (plus
    1e-3 deg: a noise-free twin log rounds an axle resting 0.005 deg off to the next
    0.01 deg bit), the turn radius within 0.5 % or 2 cm, and the acceleration test's
    time to 90 % of top speed within 0.2 s."""
    params = tmp_path / "params.json"
    params.write_text(json.dumps(suite_fit))
    reals = [p for p in sorted((LOGS / "real").iterdir()) if p.suffix != ".json"]
    checked = check_replayed_twins(reals, params, tmp_path, table1_floor_deg=0.011, twin_suffix=".blf")
    # five turn tests and the minimum radius (two axles each), their radii, one acceleration
    assert checked["table1"] >= 12 and checked["radius"] >= 4 and checked["t90"] == 1, checked
