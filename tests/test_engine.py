"""The engine identified from the bus (issue 17): a tractor whose engine is not the
model's built-in one gives its own full-load curve, governor and friction back, and the
parameters file carries them to every simulator of the project."""

from __future__ import annotations

import json

import numpy as np
import pytest
from foreign_truth import FOREIGN_ENGINE, FOREIGN_PARAMS

from gtrac_id.ident.engine import identify_engine
from gtrac_id.ident.experiments import load_experiment
from gtrac_id.model import Params, load_params, save_params
from gtrac_id.model.powertrain import DEFAULT_ENGINE, EngineMap, full_load_torque_nm
from gtrac_id.model.scenarios import get_scenario
from gtrac_id.sim.logs import write_scenario_log


@pytest.fixture(scope="module")
def acceleration_log(tmp_path_factory):
    """The acceleration test of a tractor with the foreign engine, through the bus (noise,
    quantisation, EC1 by BAM)."""
    path = tmp_path_factory.mktemp("engine") / "acceleration.log"
    write_scenario_log(path, get_scenario("acceleration"), FOREIGN_PARAMS, engine=FOREIGN_ENGINE, noise=True, seed=4)
    return path


def test_the_foreign_engine_comes_back_from_its_acceleration_test(acceleration_log):
    found = identify_engine([load_experiment(acceleration_log)])
    e = found.engine
    assert {"full_load_curve", "rated_speed", "governor_droop", "idle_speed", "friction"} <= set(
        found.report["identified"]), found.report
    # the governor: set speeds within a few rpm; the droop within 10 % of itself, since
    # the full-load torque in the droop band, above every full-load sample, is the
    # built-in curve's shape carried on (the foreign curve falls three times as fast
    # there), and the throttle the droop line is fitted on depends on it
    assert abs(e.rated_rpm - FOREIGN_ENGINE.rated_rpm) < 5.0, e.rated_rpm
    assert abs(e.idle_rpm - FOREIGN_ENGINE.idle_rpm) < 10.0, e.idle_rpm
    assert abs(e.droop / FOREIGN_ENGINE.droop - 1.0) < 0.10, e.droop
    # the friction at idle within a third of the torque's 1 % bit (5.4 Nm of EC1's 540)
    assert abs(e.friction_nm[0] - FOREIGN_ENGINE.friction_nm[0]) < 2.0, e.friction_nm
    # the full-load curve where the test loads the engine to it (short of the last 50 rpm
    # below the set speed, where the governor's cut-in rounds it): within 2 % (the
    # torque's noise and 1 % steps), not the built-in curve (which is up to 9 % off there)
    lo, hi = found.report["full_load_measured_rpm"]
    rpm = np.linspace(max(lo, 1000.0), hi - 50.0, 12)
    w = rpm / (60.0 / (2.0 * np.pi))
    truth = np.array([float(full_load_torque_nm(x, FOREIGN_ENGINE)) for x in w])
    got = np.array([float(full_load_torque_nm(x, e)) for x in w])
    builtin = np.array([float(full_load_torque_nm(x, DEFAULT_ENGINE)) for x in w])
    assert np.max(np.abs(got / truth - 1.0)) < 0.02, np.c_[rpm, got, truth]
    assert np.max(np.abs(builtin / truth - 1.0)) > 0.05
    assert hi - lo > 800.0  # the launch sweeps most of the speed range at full load


def test_what_the_logs_cannot_tell_keeps_the_given_engine_and_says_so(tmp_path):
    """A turn at constant speed never loads the engine to its full-load curve: the curve
    stays the given one, with a warning; the governor is still found."""
    path = tmp_path / "turn.log"
    write_scenario_log(path, get_scenario("turn_20_0"), FOREIGN_PARAMS, engine=FOREIGN_ENGINE, noise=True, seed=2)
    found = identify_engine([load_experiment(path)])
    assert "full_load_curve" not in found.report["identified"]
    assert found.engine.full_load_nm == DEFAULT_ENGINE.full_load_nm
    assert any("full-load curve" in w for w in found.warnings), found.warnings


def test_without_ec1_no_engine_is_made_up(tmp_path):
    from gtrac_id.ident.experiments import Experiment

    path = tmp_path / "turn.log"
    write_scenario_log(path, get_scenario("turn_20_0"), Params(), noise=True, seed=2)
    exp: Experiment = load_experiment(path)
    del exp.channels["engine_torque_pct"]  # a log without EC1: the torque is not known in Nm
    found = identify_engine([exp])
    assert found.engine == DEFAULT_ENGINE and not found.report["identified"]
    assert any("torque in Nm" in w for w in found.warnings)


def test_the_params_file_carries_the_engine_and_every_simulator_uses_it(tmp_path, acceleration_log):
    """``engine`` in the parameters file: read back equal, refused when not physical, and
    ``simulate`` with it drives the identified engine (its full-load torque on the bus)."""
    from gtrac_id.cli import main
    from gtrac_id.errors import ParamsError

    p = tmp_path / "p.json"
    save_params(p, FOREIGN_PARAMS, engine=FOREIGN_ENGINE, engine_identification={"identified": ["rated_speed"]})
    pf = load_params(p)
    assert pf.engine == FOREIGN_ENGINE and pf.engine_identification == {"identified": ["rated_speed"]}
    doc = json.loads(p.read_text())
    bad = dict(doc, engine=dict(doc["engine"], governor_droop=2.0))
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(ParamsError, match="droop"):
        load_params(tmp_path / "bad.json")
    (tmp_path / "odd.json").write_text(json.dumps(dict(doc, engine=dict(doc["engine"], turbo=True))))
    with pytest.raises(ParamsError, match="unknown key 'turbo'"):
        load_params(tmp_path / "odd.json")
    # the twin of this file replays the acceleration test on the foreign engine: its top
    # engine speed is the foreign governor's, not the built-in one's (2200 rpm rated)
    twin = tmp_path / "twin.log"
    assert main(["simulate", "--params", str(p), "--replay", str(acceleration_log), "-o", str(twin)]) == 0
    real_top = _top_engine_rpm(acceleration_log)
    twin_top = _top_engine_rpm(twin)
    assert abs(twin_top - real_top) < 0.01 * real_top, (twin_top, real_top)
    builtin = tmp_path / "builtin.json"
    save_params(builtin, FOREIGN_PARAMS)
    other = tmp_path / "twin_builtin.log"
    assert main(["simulate", "--params", str(builtin), "--replay", str(acceleration_log), "-o", str(other)]) == 0
    assert abs(_top_engine_rpm(other) - real_top) > 0.03 * real_top


def _top_engine_rpm(path) -> float:
    from gtrac_id.decoding.pipeline import decode

    table, _ = decode(path)
    rpm = table["engine_speed_rpm"].dropna().to_numpy()
    return float(np.median(rpm[-200:]))


def test_engine_map_refuses_what_is_not_an_engine():
    with pytest.raises(ValueError, match="increasing"):
        EngineMap(full_load_rpm=(1000.0, 900.0), full_load_nm=(300.0, 310.0)).check()
    with pytest.raises(ValueError, match="idle"):
        EngineMap(idle_rpm=2500.0).check()
    assert EngineMap.from_dict(DEFAULT_ENGINE.to_dict()) == DEFAULT_ENGINE
