"""The fit on logs of a tractor that is not the fitted model (issue 17: no inverse crime).

The logs come from :mod:`foreign_truth`: the LuGre level (tyre forces that saturate, load
transfer, the drive force's lateral component) with an engine unlike the built-in one,
sensors one control cycle late, re-timed as a real logger stamps them.  ``gtrac-id fit``
is called as the acceptance benchmark calls it, fitting ``dynamic-linear``; its vehicle
stages must converge from the defaults, and the fitted twin replaying the logs'
commands must reproduce the tests: Table 1 within 0.1 % or 0.01 deg, the turn radius
within 0.5 % or 2 cm, the acceleration's time to 90 % of top speed within 0.2 s.  The
parameters that absorb the mismatch are printed (``-s``) and kept in the README.

Slow (eight logs, minutes): runs with ``GTRAC_ID_SLOW_TESTS=1``, as ``.ci/run`` does.
"""

from __future__ import annotations

import json
import os

import pytest
from foreign_truth import FOREIGN_ENGINE, FOREIGN_PARAMS, write_foreign_log
from twin_goals import check_replayed_twins

from gtrac_id.cli import main
from gtrac_id.model.scenarios import list_scenarios

pytestmark = pytest.mark.skipif(os.environ.get("GTRAC_ID_SLOW_TESTS") != "1",
                                reason="the fit of eight foreign logs takes minutes: set GTRAC_ID_SLOW_TESTS=1")

FIXES = {"wheelbase_m": 2.5, "driveline_efficiency": 0.85, "rolling_radius_m": 0.74, "antenna_x_m": 1.2}


@pytest.fixture(scope="module")
def foreign(tmp_path_factory):
    d = tmp_path_factory.mktemp("foreign")
    logs = d / "logs"
    for i, sc in enumerate(list_scenarios()):
        write_foreign_log(logs / f"{sc.name}.log", sc, seed=i + 1)
    out = d / "params.json"
    argv = ["fit", str(logs), "-o", str(out), "-q"]
    for k, v in FIXES.items():
        argv += ["--fix", f"{k}={v!r}"]
    assert main(argv) == 0
    return {"dir": d, "logs": logs, "params": out, "doc": json.loads(out.read_text())}


def test_the_vehicle_stages_converge_from_the_defaults(foreign):
    fit = foreign["doc"]["fit"]
    assert all(s["success"] for s in fit["stages"]), fit["stages"]
    assert all(s["iterations"] < 100 for s in fit["stages"]), fit["stages"]
    statuses = {e["status"] for e in foreign["doc"]["parameters"].values()}
    assert "not converged" not in statuses and "not fitted" not in statuses, statuses


def test_what_the_bus_measures_directly_comes_back(foreign):
    """The steering (its own sub-model, the same at every level) and the engine, read off
    the bus, come back; the body's longitudinal parameters, fitted on the bus's torque,
    within 5 % and 10 % though the tyres are not the model's."""
    got = {n: e["value"] for n, e in foreign["doc"]["parameters"].items()}
    t = FOREIGN_PARAMS
    for name in ("steer_time_constant_front_s", "steer_time_constant_rear_s", "steer_rate_limit_front_deg_s",
                 "steer_rate_limit_rear_deg_s"):
        assert abs(got[name] / getattr(t, name) - 1.0) < 0.01, (name, got[name])
    assert abs(got["steer_deadband_deg"] - t.steer_deadband_deg) < 0.01
    assert abs(got["steer_limit_front_deg"] - t.steer_limit_front_deg) < 0.05
    assert abs(got["steer_limit_rear_deg"] - t.steer_limit_rear_deg) < 0.05
    assert abs(got["cvt_ratio_rate_per_s"] / t.cvt_ratio_rate_per_s - 1.0) < 0.02
    assert abs(got["mass_kg"] / t.mass_kg - 1.0) < 0.05, got["mass_kg"]
    assert abs(got["rolling_resistance_coeff"] / t.rolling_resistance_coeff - 1.0) < 0.10
    # the governor within 1 % of its set speeds: above the last full-load sample the
    # curve's shape is the built-in one's, and the set speed and droop that give the
    # part-load torque with it sit a few rpm off the truth's (tests/test_engine.py: 5 rpm
    # from the acceleration test alone)
    engine = foreign["doc"]["engine"]
    assert abs(engine["rated_speed_rpm"] / FOREIGN_ENGINE.rated_rpm - 1.0) < 0.01, engine
    assert abs(engine["idle_speed_rpm"] / FOREIGN_ENGINE.idle_rpm - 1.0) < 0.01, engine
    # the mismatch goes into the lateral parameters (printed with -s, in the README)
    for name in ("mass_kg", "rolling_resistance_coeff", "engine_inertia_kgm2", "front_drive_torque_share",
                 "yaw_inertia_kgm2", "cog_to_front_axle_m", "cornering_stiffness_front_n_per_rad",
                 "cornering_stiffness_rear_n_per_rad"):
        print(f"{name}: {got[name]:.6g} (truth {getattr(t, name):.6g}, {100 * (got[name] / getattr(t, name) - 1):+.1f} %)")


def test_the_fitted_twin_reproduces_the_foreign_tractor_s_tests(foreign, tmp_path):
    checked = check_replayed_twins(sorted(foreign["logs"].glob("*.log")), foreign["params"], tmp_path)
    assert checked["table1"] >= 12 and checked["radius"] >= 5 and checked["t90"] == 1, checked
