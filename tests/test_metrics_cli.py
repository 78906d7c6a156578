"""``gtrac-id metrics`` and ``gtrac-id compare`` through the CLI: the metrics/1 contract key
by key, folders, manifests, parameters, tables and one-line errors."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from gtrac_id.cli import main
from metrics_sim import sim_log, true_mean

FIGURES = ("front_axle_angle_cmd_deg", "rear_axle_angle_cmd_deg", "front_axle_angle_mean_deg",
           "rear_axle_angle_mean_deg", "turn_radius_m", "time_to_90pct_top_speed_s", "top_speed_mps")


@pytest.fixture(scope="session")
def sim_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("metrics_sim")


@pytest.fixture(scope="session")
def suite(sim_dir, tmp_path_factory) -> Path:
    """A folder of five logs: a coordinated turn, crab, minimum radius, acceleration, identification."""
    folder = tmp_path_factory.mktemp("suite")
    for name, scenario, params in (("turn.blf", "turn_35_-12", "default"), ("crab.blf", "crab_8_8", "real"),
                                   ("minimum.blf", "min_turn", "real"), ("accel.blf", "acceleration", "real"),
                                   ("ident.blf", "identification", "real")):
        shutil.copy(sim_log(sim_dir, scenario, params=params).path, folder / name)
    return folder


def _strict_json(path: Path) -> dict:
    def no_constant(name):
        raise AssertionError(f"{name} is not JSON")

    return json.loads(path.read_text(), parse_constant=no_constant)


def test_metrics_json_contract_key_by_key(suite, tmp_path, monkeypatch):
    monkeypatch.chdir(suite)
    given = ["./turn.blf", "crab.blf", str(suite / "minimum.blf"), "accel.blf", "ident.blf", "turn.blf"]
    out = tmp_path / "m.json"
    assert main(["metrics", *given, "--json", str(out)]) == 0
    doc = _strict_json(out)
    assert set(doc) == {"schema", "tests"} and doc["schema"] == "gtrac-id/metrics/1"
    assert [e["log"] for e in doc["tests"]] == given  # one entry per log, its path as given
    kinds = [e["test"] for e in doc["tests"]]
    assert kinds == ["turn", "turn", "min_turn_radius", "acceleration", "other", "turn"]
    for e in doc["tests"]:
        for key in ("log", "test", "window_s", *FIGURES, *(f + "_std" for f in FIGURES)):
            assert key in e, key
        w = e["window_s"]
        assert isinstance(w, list) and len(w) == 2 and all(isinstance(v, float) for v in w) and w[1] > w[0]
        assert w[0] > 1.7e9  # log time: these logs carry epoch seconds
        for key, value in e.items():
            if key in ("window_s", "span_s"):
                continue
            assert value is None or isinstance(value, (int, float, str)), (key, value)  # never an object
            if key.endswith("_std") and value is not None:
                assert key[:-4] in e and value >= 0
    turn, crab, minimum, accel, ident = doc["tests"][:5]
    assert turn["turn_radius_m"] > 2.0 and turn["turn_radius_m_std"] > 0
    assert turn["front_axle_angle_cmd_deg"] == 35.0 and turn["rear_axle_angle_cmd_deg"] == -12.0
    assert turn["top_speed_mps"] is None and turn["time_to_90pct_top_speed_s"] is None
    assert crab["turn_radius_m"] is None and crab["crab_angle_deg"] > 0
    assert minimum["front_axle_angle_cmd_deg"] == 45.0 and minimum["turn_radius_m"] > 1.0
    assert accel["top_speed_mps"] > 10.0 and accel["time_to_90pct_top_speed_s"] > 1.0
    assert accel["front_axle_angle_mean_deg"] is None and accel["turn_radius_m"] is None
    assert all(ident[f] is None for f in FIGURES)
    assert doc["tests"][5] == {**turn, "log": "turn.blf"}  # the same log, the same figures


def test_metrics_on_a_folder_and_the_table(suite, tmp_path, capsys):
    out = tmp_path / "m.json"
    assert main(["metrics", str(suite), "--json", str(out)]) == 0
    doc = _strict_json(out)
    assert [Path(e["log"]).name for e in doc["tests"]] == sorted(p.name for p in suite.iterdir())
    assert main(["metrics", str(suite / "turn.blf"), str(suite / "accel.blf")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[:3] == ["log", "test", "name"] and len(lines) == 3
    assert "turn_35_-12" in lines[1] and "acceleration" in lines[2]


def test_manifest_window_override_through_the_cli(sim_dir, tmp_path):
    log = sim_log(sim_dir, "turn_35_-12")
    folder = tmp_path / "logs"
    folder.mkdir()
    shutil.copy(log.path, folder / "t.blf")
    window = [log.start_s + 20.0, log.start_s + 31.5]
    (folder / "manifest.yaml").write_text(
        "schema: gtrac-id/manifest/1\nlogs:\n"
        f"- log: t.blf\n  kind: twin\n  test: turn_35_-12\n  test_kind: turn\n  window_s: [{window[0]!r}, {window[1]!r}]\n")
    out = tmp_path / "m.json"
    assert main(["metrics", str(folder), "--json", str(out)]) == 0  # the manifest beside the logs
    (e,) = _strict_json(out)["tests"]
    assert e["window_s"] == window and e["window_source"] == "manifest" and e["kind"] == "twin"
    for axle in ("front", "rear"):
        assert abs(e[f"{axle}_axle_angle_mean_deg"] - true_mean(log, f"{axle}_axle_angle_deg", tuple(window))) < 0.01
    assert main(["metrics", str(folder), "--no-manifest", "--json", str(out)]) == 0
    (auto,) = _strict_json(out)["tests"]
    assert auto["window_source"] == "auto" and auto["window_s"] != window and auto["kind"] is None


def test_params_give_the_rear_axle_radius_and_iso_diameter(sim_dir, tmp_path):
    from gtrac_id.model import save_params

    log = sim_log(sim_dir, "turn_35_-12")
    params = save_params(tmp_path / "p.json", log.params)
    out = tmp_path / "m.json"
    assert main(["metrics", str(log.path), "--no-manifest", "--json", str(out)]) == 0
    (bare,) = _strict_json(out)["tests"]
    assert bare["rear_axle_turn_radius_m"] is None and bare["turning_diameter_iso789_m"] is None
    assert main(["metrics", str(log.path), "--params", str(params), "--track-m", "1.9", "--json", str(out)]) == 0
    (e,) = _strict_json(out)["tests"]
    assert e["rear_axle_turn_radius_m"] > 0 and e["turning_diameter_iso789_m"] > 2 * e["rear_axle_turn_radius_m"]
    assert e["turn_radius_m"] == bare["turn_radius_m"]
    # The track can come from the manifest entry instead (front, rear).
    man = tmp_path / "manifest.yaml"
    man.write_text(f"schema: gtrac-id/manifest/1\nlogs:\n- log: {log.path}\n  track_m: [1.9, 1.9]\n")
    assert main(["metrics", str(log.path), "--params", str(params), "--manifest", str(man), "--json", str(out)]) == 0
    (m,) = _strict_json(out)["tests"]
    assert m["turning_diameter_iso789_m"] == e["turning_diameter_iso789_m"]


def test_compare_cli_table_and_json(sim_dir, tmp_path, capsys):
    real = sim_log(sim_dir, "turn_35_-12", params="real")
    twin = sim_log(sim_dir, "turn_35_-12")
    assert main(["compare", str(real.path), str(twin.path)]) == 0
    text = capsys.readouterr().out
    assert "front" in text and "rear" in text and "heading: RMSE" in text and "turn_radius_m" in text
    out = tmp_path / "c.json"
    assert main(["compare", str(real.path), str(twin.path), "--json", str(out)]) == 0
    doc = _strict_json(out)
    assert doc["schema"] == "gtrac-id/compare/1" and len(doc["comparisons"]) == 1
    c = doc["comparisons"][0]
    assert [r["axle"] for r in c["table1"]] == ["front", "rear"]
    for r in c["table1"]:
        assert r["difference_pct"] == pytest.approx(100 * (r["twin_mean_deg"] - r["real_mean_deg"]) / abs(r["real_mean_deg"]))


def test_compare_folders_pair_logs_by_test(sim_dir, tmp_path):
    real_dir, twin_dir = tmp_path / "real", tmp_path / "twin"
    real_dir.mkdir(), twin_dir.mkdir()
    shutil.copy(sim_log(sim_dir, "turn_35_-12", params="real").path, real_dir / "a.blf")
    shutil.copy(sim_log(sim_dir, "acceleration", params="real").path, real_dir / "b.blf")
    shutil.copy(sim_log(sim_dir, "turn_35_-12").path, twin_dir / "x.blf")
    out = tmp_path / "c.json"
    assert main(["compare", str(real_dir), str(twin_dir), "--json", str(out)]) == 0
    doc = _strict_json(out)
    assert [(c["real"]["log"], c["twin"]["log"]) for c in doc["comparisons"]] == [(str(real_dir / "a.blf"),
                                                                                 str(twin_dir / "x.blf"))]
    assert doc["unmatched"] == {"real": [str(real_dir / "b.blf")], "twin": []}


@pytest.mark.parametrize("argv_tail, message", [
    (["missing.log"], "missing.log: no such file or folder"),
    (["GARBAGE"], "no readable CAN frame"),
    (["TURN", "--track-m", "abc", "--params", "P"], "--track-m: 'abc'"),
    (["TURN", "--track-m", "1.9"], "--track-m needs --params"),
    (["TURN", "--manifest", "BADMAN"], "not a manifest"),
    (["TURN", "--params", "BADPARAMS"], "BADPARAMS"),
])
def test_metrics_bad_inputs_are_one_line(sim_dir, tmp_path, capsys, monkeypatch, argv_tail, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "garbage.log").write_text("not a log at all\n")
    (tmp_path / "bad.yaml").write_text("- just a list\n")
    (tmp_path / "p.json").write_text('{"schema": "gtrac-id/params/1", "parameters": {"nonsense_m": {"value": 1}}}')
    names = {"GARBAGE": "garbage.log", "TURN": str(sim_log(sim_dir, "turn_35_-12").path), "P": "p.json",
             "BADMAN": "bad.yaml", "BADPARAMS": "p.json"}
    argv = ["metrics", *(names.get(a, a) for a in argv_tail)]
    message = message.replace("BADPARAMS", "p.json")
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0]


def test_compare_bad_inputs_are_one_line(sim_dir, tmp_path, capsys):
    turn, accel = sim_log(sim_dir, "turn_35_-12").path, sim_log(sim_dir, "acceleration", params="real").path
    for argv, message in ((["compare", str(turn), str(accel)], "compare logs of the same test"),
                          (["compare", str(turn), str(tmp_path)], "two log files or two folders"),
                          (["compare", str(turn), str(tmp_path / "nope.blf")], "no such file")):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and message in err[0]
