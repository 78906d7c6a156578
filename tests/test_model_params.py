"""The parameters dataclass, the gtrac-id/params/1 file and the --fix/--prior options."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gtrac_id.errors import ParamsError
from gtrac_id.model.params import (
    PARAM_INFO,
    PARAM_NAMES,
    SCHEMA,
    Params,
    load_params,
    parse_fix,
    parse_prior,
    save_params,
)

CANONICAL = """mass_kg, yaw_inertia_kgm2, wheelbase_m, cog_to_front_axle_m,
cornering_stiffness_front_n_per_rad, cornering_stiffness_rear_n_per_rad,
steer_time_constant_front_s, steer_time_constant_rear_s, steer_rate_limit_front_deg_s,
steer_rate_limit_rear_deg_s, steer_deadband_deg, steer_limit_front_deg, steer_limit_rear_deg,
rolling_radius_m, rolling_resistance_coeff, driveline_efficiency, cvt_ratio_rate_per_s,
engine_torque_scale, engine_inertia_kgm2, antenna_x_m, antenna_y_m, lugre_sigma0_per_m,
lugre_sigma1_per_m, lugre_sigma2_s_per_m, lugre_mu_c, lugre_mu_s, lugre_vs_mps,
front_drive_torque_share, tyre_friction_coeff"""


def test_names_are_the_canonical_ones():
    names = [n.strip() for n in CANONICAL.replace("\n", " ").split(",")]
    assert list(PARAM_NAMES) == names
    assert tuple(PARAM_INFO) == PARAM_NAMES


def test_defaults_are_within_bounds_and_plausible():
    p = Params()
    for name, value in p.as_dict().items():
        info = PARAM_INFO[name]
        assert info.lower <= value <= info.upper, name
    assert 4500 <= p.mass_kg <= 5500
    assert p.wheelbase_m == pytest.approx(2.5)
    assert 0 < p.cog_to_front_axle_m < p.wheelbase_m


def test_vector_round_trip_in_fixed_order():
    p = Params().replace(mass_kg=5300.0, antenna_y_m=0.1)
    v = p.to_vector()
    assert v.shape == (len(PARAM_NAMES),)
    assert v[PARAM_NAMES.index("mass_kg")] == 5300.0
    assert Params.from_vector(v) == p
    with pytest.raises(ParamsError):
        Params.from_vector(v[:-1])
    with pytest.raises(ParamsError, match="unknown parameter 'mass'"):
        Params().replace(mass=1.0)


@pytest.mark.parametrize("suffix", [".json", ".yaml"])
def test_file_round_trip(tmp_path, suffix):
    p = Params().replace(mass_kg=5321.5, steer_deadband_deg=0.31)
    path = save_params(
        tmp_path / f"p{suffix}", p, std={"mass_kg": 40.0}, fixed={"wheelbase_m": True},
        model="dynamic-linear", fit={"solver": "ipopt", "iterations": 3},
    )
    f = load_params(path)
    assert f.params == p
    assert f.std["mass_kg"] == 40.0 and f.std["yaw_inertia_kgm2"] is None
    assert f.fixed["wheelbase_m"] is True and f.fixed["mass_kg"] is False
    assert f.model == "dynamic-linear"
    assert f.fit == {"solver": "ipopt", "iterations": 3}
    assert set(f.given) == set(PARAM_NAMES)


def test_saved_json_holds_every_parameter_with_all_fields(tmp_path):
    path = save_params(tmp_path / "p.json", Params())
    doc = json.loads(path.read_text())
    assert doc["schema"] == SCHEMA
    assert list(doc["parameters"]) == list(PARAM_NAMES)
    for name, entry in doc["parameters"].items():
        assert set(entry) == {"value", "std", "unit", "fixed"}
        assert entry["std"] is None and entry["fixed"] is False
        assert entry["unit"] == PARAM_INFO[name].unit


def test_subset_file_takes_the_rest_from_defaults(tmp_path):
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"schema": SCHEMA, "parameters": {"mass_kg": {"value": 5300}}}))
    f = load_params(path)
    assert f.params.mass_kg == 5300.0
    assert f.params.wheelbase_m == Params().wheelbase_m
    assert f.given == ("mass_kg",)


def test_yaml_subset(tmp_path):
    path = tmp_path / "p.yml"
    path.write_text("parameters:\n  wheelbase_m: {value: 2.6}\n")
    assert load_params(path).params.wheelbase_m == 2.6


@pytest.mark.parametrize(
    "parameters, message",
    [
        ({"x": {"value": 1}}, "unknown parameter 'x'"),
        ({"mass_kg": 5300}, "entry must be an object with a 'value'"),
        ({"mass_kg": {"std": 3}}, "entry must be an object with a 'value'"),
        ({"mass_kg": {"value": "heavy"}}, "is not a finite number"),
        ({"mass_kg": {"value": True}}, "is not a finite number"),
        ({"mass_kg": {"value": -1}}, "outside"),
        ({"mass_kg": {"value": 5000, "std": -1}}, "std"),
        ({"mass_kg": {"value": 5000, "unit": "g"}}, "unit 'g' is not 'kg'"),
        ({"mass_kg": {"value": 5000, "fixed": "yes"}}, "fixed must be true or false"),
        ({"mass_kg": {"value": 5000, "sigma": 1}}, "unknown key 'sigma'"),
    ],
)
def test_bad_entries_are_one_line_errors_with_the_path(tmp_path, parameters, message):
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"schema": SCHEMA, "parameters": parameters}))
    with pytest.raises(ParamsError, match=message) as info:
        load_params(path)
    assert info.value.path == str(path)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    "text, message",
    [
        ("{not json", "not valid JSON"),
        ('{"schema": "other/1"}', "schema 'other/1'"),
        ('{"params": {}}', "unknown key 'params'"),
        ("[1, 2]", "object at the top"),
        ('{"model": "quantum"}', "unknown model"),
    ],
)
def test_bad_documents(tmp_path, text, message):
    path = tmp_path / "p.json"
    path.write_text(text)
    with pytest.raises(ParamsError, match=message):
        load_params(path)


def test_missing_file(tmp_path):
    with pytest.raises(ParamsError, match="cannot read"):
        load_params(tmp_path / "absent.json")


def test_parse_fix():
    assert parse_fix("mass_kg=5300") == ("mass_kg", 5300.0)
    assert parse_fix(" steer_deadband_deg = 0.25 ") == ("steer_deadband_deg", 0.25)


@pytest.mark.parametrize(
    "text, message",
    [
        ("mass_kg", "is not NAME=VALUE"),
        ("mass_kg=", "is not NAME=VALUE"),
        ("massa=5", "unknown parameter 'massa'"),
        ("mass_kg=heavy", "'heavy' is not a number"),
        ("mass_kg=nan", "not a finite number"),
        ("mass_kg=-5", "outside"),
    ],
)
def test_parse_fix_errors(text, message):
    with pytest.raises(ParamsError, match=message) as info:
        parse_fix(text)
    assert "\n" not in str(info.value)


def test_parse_prior():
    assert parse_prior("mass_kg=5300:50") == ("mass_kg", 5300.0, 50.0)
    name, mean, std = parse_prior("antenna_x_m=-0.5:0.1")
    assert (name, mean, std) == ("antenna_x_m", -0.5, 0.1)


@pytest.mark.parametrize(
    "text, message",
    [
        ("mass_kg=5300", "is not NAME=MEAN:STD"),
        ("mass=5300:5", "unknown parameter 'mass'"),
        ("mass_kg=a:5", "'a' is not a number"),
        ("mass_kg=5300:b", "'b' is not a number"),
        ("mass_kg=5300:0", "std 0 must be > 0"),
        ("mass_kg=5300:-3", "must be > 0"),
        ("mass_kg=1e9:3", "mean 1e\\+09 is outside"),
    ],
)
def test_parse_prior_errors(text, message):
    with pytest.raises(ParamsError, match=message):
        parse_prior(text)


def test_vector_dtype():
    assert Params().to_vector().dtype == np.float64


def test_relations_between_parameters_are_checked(tmp_path):
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"parameters": {"cog_to_front_axle_m": {"value": 2.6}}}))
    with pytest.raises(ParamsError, match="inside the wheelbase"):
        load_params(path)
    path.write_text(json.dumps({"parameters": {"lugre_mu_s": {"value": 0.5}}}))
    with pytest.raises(ParamsError, match="lugre_mu_s"):
        load_params(path)
    assert Params().check() == Params()


@pytest.mark.parametrize("suffix", [".json", ".yaml"])
def test_the_file_carries_the_transmission(tmp_path, suffix):
    path = tmp_path / f"p{suffix}"
    save_params(path, Params(), model="dynamic-linear", transmission="stepped")
    pf = load_params(path)
    assert pf.transmission == "stepped" and pf.model == "dynamic-linear"
    save_params(path, Params())  # not given: not written, read as the CVT
    assert "transmission" not in path.read_text() and load_params(path).transmission == "cvt"
    with pytest.raises(ParamsError, match="transmission"):
        save_params(path, Params(), transmission="manual")


def test_an_unknown_transmission_is_a_one_line_error_naming_the_file(tmp_path):
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"schema": SCHEMA, "transmission": "manual", "parameters": {}}))
    with pytest.raises(ParamsError) as info:
        load_params(path)
    msg = str(info.value)
    assert "p.json" in msg and "'manual'" in msg and "cvt or stepped" in msg and "\n" not in msg
