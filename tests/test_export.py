"""``gtrac-id export --to json|yaml|twin`` and the errors every target shares."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gtrac_id.cli import main
from gtrac_id.errors import ParamsError, UsageError
from gtrac_id.export import TARGETS, export_params
from gtrac_id.export.source import model_parameters, required_parameters
from gtrac_id.model.params import PARAM_INFO, PARAM_NAMES, Params, load_params, save_params


def _fitted_file(path, **kw):
    """A params file as a fit writes it: every parameter, std, fixed, correlation, fit block."""
    params = Params().replace(mass_kg=5312.123456789012, yaw_inertia_kgm2=7012.5, steer_limit_front_deg=38.25,
                              steer_rate_limit_rear_deg_s=17.0 + 1e-13, antenna_x_m=1.1 / 3)
    std = {"mass_kg": 41.7, "yaw_inertia_kgm2": 310.0, "steer_limit_front_deg": 0.31}
    names = ["mass_kg", "yaw_inertia_kgm2", "steer_limit_front_deg"]
    corr = {"names": names, "matrix": [[1.0, 0.4123, -0.1], [0.4123, 1.0, 0.05], [-0.1, 0.05, 1.0]]}
    fit = {"logs": ["logs/real/turn_20_0.blf", "logs/real/turn_35_-12.blf"], "rmse": {"yaw_rate_dps": 0.4012},
           "solver": "ipopt", "iterations": 23, "seconds": 4.1, "converged": True, "note": None}
    kw.setdefault("model", "dynamic-linear")
    return save_params(path, params, std=std, fixed={"wheelbase_m": True}, correlation=corr, fit=fit, **kw)


@pytest.mark.parametrize("src_suffix, to, out_suffix", [
    (".json", "yaml", ".yaml"), (".yaml", "json", ".json"), (".json", "json", ".json"), (".yml", "yaml", ".yml")])
def test_json_and_yaml_round_trip_exactly(tmp_path, src_suffix, to, out_suffix):
    src = _fitted_file(tmp_path / f"fit{src_suffix}", transmission="stepped")
    out = export_params(src, to, tmp_path / f"out{out_suffix}")
    assert load_params(out) == load_params(src)  # values, std, fixed, given, model, transmission, sections
    back = export_params(out, "json" if to == "yaml" else "yaml", tmp_path / ("back.json" if to == "yaml" else "back.yaml"))
    assert load_params(back) == load_params(src)


def test_a_partial_file_stays_partial(tmp_path):
    src = tmp_path / "partial.yaml"
    src.write_text("schema: gtrac-id/params/1\nparameters:\n  steer_time_constant_front_s: {value: 0.31, std: 0.02}\n"
                   "  mass_kg: {value: 5100}\n")
    out = export_params(src, "json", tmp_path / "partial.json")
    doc = json.loads(out.read_text())
    assert list(doc["parameters"]) == ["steer_time_constant_front_s", "mass_kg"]  # the file's, in its order
    assert "model" not in doc and doc["transmission"] == "cvt"
    assert load_params(out) == load_params(src)


_float = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_round_trip_keeps_every_digit(tmp_path, data):
    # (the pairs that must keep an order between them are left at their defaults)
    free = [n for n in PARAM_NAMES if n not in ("wheelbase_m", "cog_to_front_axle_m", "lugre_mu_c", "lugre_mu_s")]
    names = data.draw(st.lists(st.sampled_from(free), unique=True, max_size=8))
    params = {}
    for n in names:
        info = PARAM_INFO[n]
        value = data.draw(st.floats(info.lower, info.upper))
        params[n] = {"value": value, "std": data.draw(st.none() | st.floats(0, 1e6)), "fixed": data.draw(st.booleans())}
    extra = data.draw(st.dictionaries(st.text(min_size=1, max_size=5), _float | st.text(max_size=5) | st.integers()
                                      | st.lists(_float, max_size=3), max_size=4))
    doc = {"schema": "gtrac-id/params/1", "parameters": params, "fit": {"extra": extra}}
    src = tmp_path / "src.json"
    src.write_text(json.dumps(doc))
    for to, suffix in (("yaml", ".yaml"), ("json", ".json")):
        out = export_params(src, to, tmp_path / f"out{suffix}")
        assert load_params(out) == load_params(src)


def test_twin_config_is_what_simulate_and_the_twin_read(tmp_path):
    from gtrac_id.twin.twin import resolve_params

    src = tmp_path / "partial.json"  # no model: simulate and the twin take dynamic-linear
    given_names = model_parameters("dynamic-linear", "stepped")
    src.write_text(json.dumps({"schema": "gtrac-id/params/1", "transmission": "stepped", "parameters": {
        n: {"value": getattr(Params(), n) * (1.05 if n in ("mass_kg", "steer_rate_limit_front_deg_s") else 1.0)}
        for n in given_names}}))
    for suffix in (".json", ".yaml"):
        out = export_params(src, "twin", tmp_path / f"twin{suffix}")
        pf = load_params(out)
        assert pf.model == "dynamic-linear" and pf.transmission == "stepped"
        assert set(pf.given) == set(PARAM_NAMES)  # every parameter written: defaults may change, the twin not
        assert pf.params == load_params(src).params
        assert resolve_params(out) == resolve_params(src) == (pf.params, "dynamic-linear", "stepped")


def test_simulate_accepts_the_twin_config_and_drives_the_same_tractor(tmp_path):
    import gtrac_id

    src = _fitted_file(tmp_path / "fit.json", model="kinematic", transmission="stepped")
    twin = tmp_path / "twin.yaml"
    assert main(["export", str(src), "--to", "twin", "-o", str(twin)]) == 0
    scenario = tmp_path / "short.json"
    scenario.write_text(json.dumps({
        "name": "short", "kind": "other", "duration_s": 3.0,
        "segments": [{"channel": "speed", "type": "step", "start_s": 0.2, "end_s": 3.0, "value": 2.0},
                     {"channel": "front", "type": "step", "start_s": 1.0, "end_s": 3.0, "value": 15.0}]}))
    logs = {}
    for name, params in (("fit", src), ("twin", twin)):
        logs[name] = tmp_path / f"{name}.log"
        assert main(["simulate", "--params", str(params), "--scenario", str(scenario), "-o", str(logs[name])]) == 0
    a, _ = gtrac_id.decode(logs["fit"])
    b, _ = gtrac_id.decode(logs["twin"])
    assert len(a) > 100 and list(a.columns) == list(b.columns)
    for col in ("front_axle_angle_deg", "engine_speed_rpm", "yaw_rate_dps", "x_m", "y_m", "wheel_speed_mps"):
        np.testing.assert_array_equal(a[col].to_numpy(), b[col].to_numpy(), err_msg=col)
    assert np.nanmax(a["front_axle_angle_deg"]) > 10  # the steer step was driven


def test_unknown_parameters_are_all_named_in_one_line(tmp_path, capsys):
    src = tmp_path / "typo.json"
    src.write_text(json.dumps({"parameters": {"mass": {"value": 5000}, "wheelbase_m": {"value": 2.5},
                                              "yaw_inertia": {"value": 7000}, "zz_top": {"value": 1}}}))
    with pytest.raises(ParamsError) as exc:
        export_params(src, "yaml", tmp_path / "x.yaml")
    text = str(exc.value)
    assert text.startswith(str(src)) and "'mass' (did you mean mass_kg?)" in text
    assert "'yaw_inertia' (did you mean yaw_inertia_kgm2?)" in text and "'zz_top'" in text and "\n" not in text
    assert main(["export", str(src), "--to", "urdf", "-o", str(tmp_path / "x.urdf")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "zz_top" in err
    assert not (tmp_path / "x.urdf").exists()


@pytest.mark.parametrize("to", [t for t in TARGETS if t not in ("json", "yaml")])
def test_missing_required_parameters_are_named_unless_defaults_are_allowed(tmp_path, to):
    src = tmp_path / "steer.json"
    src.write_text(json.dumps({"model": "kinematic", "parameters": {
        "steer_limit_front_deg": {"value": 41.0}, "steer_rate_limit_front_deg_s": {"value": 22.0, "std": 0.5}}}))
    out = tmp_path / ("out.fmu" if to == "fmu" else f"out.{'json' if to == 'twin' else to}")
    with pytest.raises(ParamsError) as exc:
        export_params(src, to, out)
    text = str(exc.value)
    need = required_parameters(to, load_params(src))
    missing = [n for n in need if n not in ("steer_limit_front_deg", "steer_rate_limit_front_deg_s")]
    assert f"--to {to} needs: {', '.join(missing)} " in text and "--allow-defaults" in text
    assert "steer_limit_front_deg," not in text and not out.exists()
    if to in ("urdf", "sdf", "twin"):  # (fmu: the same path, built in test_export_fmu)
        export_params(src, to, out, allow_defaults=True)
        assert out.exists()


def test_required_sets_follow_the_model():
    kin = model_parameters("kinematic", "cvt")
    assert "mass_kg" in kin and "cornering_stiffness_front_n_per_rad" not in kin and "lugre_mu_c" not in kin
    assert "cvt_ratio_rate_per_s" not in model_parameters("dynamic-linear", "stepped")
    assert set(model_parameters("dynamic-lugre", "cvt")) == set(PARAM_NAMES)


def test_output_names_that_cannot_be_read_back_are_refused(tmp_path):
    src = _fitted_file(tmp_path / "fit.json")
    with pytest.raises(UsageError, match=r"out\.json: --to yaml writes YAML"):
        export_params(src, "yaml", tmp_path / "out.json")
    with pytest.raises(UsageError, match="--to json writes JSON"):
        export_params(src, "json", tmp_path / "out.yml")
    with pytest.raises(UsageError, match="name the output .fmu"):
        export_params(src, "fmu", tmp_path / "out.zip")
    with pytest.raises(UsageError, match="unknown export target 'stl'"):
        export_params(src, "stl", tmp_path / "out.stl")


def test_the_command_is_a_thin_layer(tmp_path, capsys):
    from gtrac_id.commands import export as command

    src = _fitted_file(tmp_path / "fit.json")
    parser = command.build_parser("gtrac-id export")
    args = parser.parse_args([str(src), "--to", "yaml", "-o", str(tmp_path / "a" / "fit.yaml")])
    assert isinstance(args, argparse.Namespace) and command.run(args) == 0
    assert load_params(tmp_path / "a" / "fit.yaml") == load_params(src)
    assert "fit.yaml: yaml of" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parser.parse_args([str(src), "--to", "stl", "-o", "x"])
    assert main(["export", str(src), "--to", "urdf", "-o", str(tmp_path / "t.urdf"), "--track-m", "-1"]) == 2
    assert "--track-m" in capsys.readouterr().err
    missing = tmp_path / "nope.json"
    assert main(["export", str(missing), "--to", "json", "-o", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {missing}: cannot read") and err.count("\n") == 1
