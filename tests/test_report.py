"""The validation report (gtrac-id report): sections, numbers against the metrics, PDF, params.

The sample suite's report is built once per session (HTML and PDF); its numbers are
held to the ``gtrac-id metrics`` and ``gtrac-id compare`` documents of the same logs and
to the decode summaries.  A second report replays two real logs with the parameters
that made them (a twin simulated on the fly with the true parameters must pass every
check) and shows a params document the test writes.
"""

from __future__ import annotations

import base64
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from gtrac_id.cli import main
from report_helpers import LOGS, REPO, parse_report, table_dicts
from run_once import made_once

SECTIONS = ["Summary", "Table 1: mean axle angles of the turn tests", "Turn tests", "Minimum turn radius",
            "Acceleration", "Other logs", "Data: frame accounting and nodes of every log"]
TURNS = ["turn_10_10", "turn_20_0", "turn_35_0", "turn_20_-6", "turn_35_-12"]


def _make_suite(folder: Path) -> None:
    assert main(["report", str(LOGS), "-o", str(folder / "validation.html"), "-q"]) == 0
    assert main(["metrics", str(LOGS), "--json", str(folder / "metrics.json")]) == 0
    assert main(["compare", str(LOGS / "real"), str(LOGS / "twin"), "--json", str(folder / "compare.json")]) == 0


@pytest.fixture(scope="session")
def suite(tmp_path_factory):
    """The report of logs/ (HTML + PDF), and the metrics and compare documents of logs/
    (made once per run for every worker)."""
    folder = made_once(tmp_path_factory, "report-suite", _make_suite)
    out = folder / "validation.html"
    doc = json.loads((folder / "metrics.json").read_text())
    by_key = {}
    for e in doc["tests"]:
        kind = "twin" if "/twin/" in e["log"] else "real"
        by_key[(e["name"], kind)] = e
    return {"html": out, "parsed": parse_report(out), "metrics": by_key,
            "compare": {c["name"]: c for c in json.loads((folder / "compare.json").read_text())["comparisons"]}}


def _close(text: str, value: float | None, digits: int) -> bool:
    if value is None:
        return text == "-"
    return abs(float(text) - value) <= 0.5 * 10 ** -digits + 1e-12


def test_sections_in_order_and_unique_ids(suite):
    p = suite["parsed"]
    assert [re.sub(r"^\d+ ", "", h) for h in p.h2] == SECTIONS
    assert [int(h.split()[0]) for h in p.h2] == list(range(1, len(SECTIONS) + 1))
    assert sorted({i for i in p.ids if p.ids.count(i) > 1}) == [], "duplicate HTML ids"
    for t in TURNS:
        assert t in p.h3
    for table in ("worst", "summary-checks", "tolerances", "table1", "min-turn-radius-figures", "acceleration-figures",
                  "frame-accounting", "nodes", "other-tests-table"):
        assert table in p.tables, table


def test_table1_equals_metrics_and_compare(suite):
    rows = table_dicts(suite["parsed"].tables["table1"])
    assert [r["test"] for r in rows] == [t for t in TURNS for _ in (0, 1)]
    for r in rows:
        real, twin = suite["metrics"][(r["test"], "real")], suite["metrics"][(r["test"], "twin")]
        axle = r["axle"]
        assert _close(r["setpoint (deg)"], real[f"{axle}_axle_angle_cmd_deg"], 2)
        assert _close(r["real mean (deg)"], real[f"{axle}_axle_angle_mean_deg"], 3)
        assert _close(r["twin mean (deg)"], twin[f"{axle}_axle_angle_mean_deg"], 3)
        c = next(x for x in suite["compare"][r["test"]]["table1"] if x["axle"] == axle)
        assert _close(r["difference (deg)"], c["difference_deg"], 3)
        if abs(c["real_mean_deg"]) >= 0.0005:
            assert _close(r["difference (%)"], c["difference_pct"], 2)
        else:  # a real mean that shows as 0.000: its percentage is noise and is not shown
            assert r["difference (%)"] == "-"


def _figure(table: dict, label: str) -> dict:
    return next(r for r in table_dicts(table) if r["figure"] == label)


def test_radii_times_and_heading_equal_metrics(suite):
    p, m = suite["parsed"], suite["metrics"]
    for name in TURNS[1:] + ["min_turn_radius"]:
        tid = "min-turn-radius-figures" if name == "min_turn_radius" else f"turn-{name}-figures"
        row = _figure(p.tables[tid], "turn radius (antenna)")
        assert _close(row["real"], m[(name, "real")]["turn_radius_m"], 3)
        assert _close(row["twin"], m[(name, "twin")]["turn_radius_m"], 3)
        assert _close(row["real 1-sigma"], m[(name, "real")]["turn_radius_m_std"], 5)
        h = _figure(p.tables[tid], "heading RMSE after alignment")
        assert _close(h["difference"], suite["compare"][name]["heading_rmse_deg"], 3)
    crab = _figure(p.tables["turn-turn_10_10-figures"], "crab angle")
    assert _close(crab["real"], m[("turn_10_10", "real")]["crab_angle_deg"], 3)
    acc = p.tables["acceleration-figures"]
    for label, key in (("time to 90 % of top speed (ground)", "time_to_90pct_top_speed_s"),
                       ("time to 90 % of top speed (wheel)", "wheel_time_to_90pct_top_speed_s"),
                       ("top speed (ground)", "top_speed_mps"), ("lowest engine speed under load", "engine_speed_min_rpm")):
        digits = 1 if key.endswith("rpm") else 3
        row = _figure(acc, label)
        assert _close(row["real"], m[("acceleration", "real")][key], digits)
        assert _close(row["twin"], m[("acceleration", "twin")][key], digits)


def test_summary_verdicts_follow_the_default_tolerances(suite):
    """Each verdict recomputed here from the compare document and the documented defaults."""
    rows = table_dicts(suite["parsed"].tables["summary-checks"])
    comp = suite["compare"]
    seen = 0
    for r in rows:
        c = comp[r["test"]]
        if r["figure"].endswith("axle mean"):
            t = next(x for x in c["table1"] if x["axle"] == r["figure"].split()[0])
            ok = abs(t["difference_deg"]) <= max(0.1, 0.01 * abs(t["real_mean_deg"]))
        elif r["figure"] == "turn radius":
            f = c["figures"]["turn_radius_m"]
            ok = abs(f["difference"]) <= 0.02 * f["real"]
        elif r["figure"] == "heading RMSE":
            ok = c["heading_rmse_deg"] <= 2.0
        elif r["figure"].startswith("time to 90 %"):
            key = "time_to_90pct_top_speed_s" if "ground" in r["figure"] else "wheel_time_to_90pct_top_speed_s"
            ok = abs(c["figures"][key]["difference"]) <= 0.5
        else:
            continue
        seen += 1
        assert r["result"] == ("PASS" if ok else "FAIL"), r
    assert seen >= 20
    verdict = suite["html"].read_text()
    n_fail = sum(r["result"] == "FAIL" for r in rows)
    n_judged = sum(r["result"] in ("PASS", "FAIL") for r in rows)
    assert f"FAIL: {n_fail} of {n_judged} checks are outside their tolerance" in verdict
    worst = table_dicts(suite["parsed"].tables["worst"])
    ratios = [float(r["|diff| / allowed"]) for r in worst]
    assert ratios == sorted(ratios, reverse=True)
    assert ratios[0] == max(float(r["|diff| / allowed"]) for r in rows if r["|diff| / allowed"] != "-")


def test_frame_accounting_equals_decode(suite):
    import gtrac_id

    rows = {r["log"]: r for r in table_dicts(suite["parsed"].tables["frame-accounting"])}
    assert len(rows) == 16
    for name in ("real/turn_20_0.asc.gz", "twin/acceleration.blf"):
        _, s = gtrac_id.decode(LOGS / name)
        row = next(r for k, r in rows.items() if k.endswith(name))
        for col, key in (("records", "records"), ("frames", "frames"), ("decoded", "decoded_frames"),
                         ("transport", "transport_frames"), ("unknown", "unknown_frames"),
                         ("malformed", "malformed_records")):
            assert int(row[col]) == s[key], (name, col)
        assert int(row["dropped frames"]) == sum(m["dropped_frames"] for m in s["messages"])
    nodes = table_dicts(suite["parsed"].tables["nodes"])
    assert [n["address"] for n in nodes] == ["0x00", "0x03", "0x13", "0x1C", "0x80", "0xF0"]
    assert all(n["claimed in"] == "16 of 16" for n in nodes)


def test_html_is_self_contained_ascii_minus(suite):
    text = suite["html"].read_text(encoding="utf-8")
    p = suite["parsed"]
    assert "\u2212" not in text
    assert p.scripts == 0
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", text)
    assert all(h.startswith("#") for h in p.links)
    assert len(p.images) >= 20
    for src in p.images:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert suite["html"].stat().st_size < 4_000_000


REPLAY_SECTIONS = ["Summary", "Table 1: mean axle angles of the turn tests", "Turn tests", "Minimum turn radius",
                   "Acceleration", "Fitted parameters", "Data: frame accounting and nodes of every log"]


def test_pdf_pages(replayed):
    """The PDF beside the HTML: numbered pages, each section on a page of its own, the
    HTML's numbers as text."""
    from pypdf import PdfReader

    pdf = replayed["html"].with_suffix(".pdf")
    reader = PdfReader(str(pdf))
    pages = [pg.extract_text() or "" for pg in reader.pages]
    assert len(pages) >= len(REPLAY_SECTIONS)
    for i, t in enumerate(pages, 1):
        assert f"validation report - page {i}" in t
        assert "\u2212" not in t
    starts = []
    for k, title in enumerate(REPLAY_SECTIONS, 1):
        where = [i for i, t in enumerate(pages) if f"{k} {title}" in t.replace("\n", " ")]
        assert where, title
        starts.append(where[-1])
    assert starts[0] == 0 and starts == sorted(starts) and len(set(starts)) == len(starts)
    text = " ".join(pages)
    p = replayed["parsed"]
    for tid in ("table1", "summary-checks", "parameters", "turn-turn_35_-12-figures", "acceleration-figures"):
        for row in p.tables[tid]["rows"]:
            for cell in row:
                if re.fullmatch(r"[-+]?\d+\.\d+", cell):
                    assert cell in text, (tid, cell)
    assert pdf.stat().st_size < 3_000_000


def _params_document(path: Path) -> dict:
    """The sample suite's true parameters with a std, correlation, warnings and residuals."""
    from gtrac_id.model.params import load_params, params_document

    pf = load_params(LOGS / "real" / "params_used.json")
    names = ["mass_kg", "yaw_inertia_kgm2", "cornering_stiffness_front_n_per_rad", "steer_time_constant_front_s"]
    std = {"mass_kg": 40.0, "yaw_inertia_kgm2": 5000.0, "cornering_stiffness_front_n_per_rad": 3000.0,
           "steer_time_constant_front_s": 0.01}
    corr = np.eye(4)
    corr[0, 1] = corr[1, 0] = 0.97
    corr[2, 3] = corr[3, 2] = -0.62
    res = np.random.default_rng(3).normal(0.0, 0.4, 200)
    doc = params_document(pf.params, std=std, model=pf.model, correlation={"names": names, "matrix": corr.tolist()},
                          fit={"logs": ["logs/real/turn_35_-12.asc.gz"], "rmse": {"yaw_rate_dps": 0.41},
                               "solver": "ipopt", "iterations": 23, "seconds": 4.1,
                               "warnings": ["steer_deadband_deg: the data hardly excite it"],
                               "residuals": {"yaw_rate_dps": {"time_s": (0.1 * np.arange(200)).tolist(),
                                                              "values": res.tolist()}}})
    path.write_text(json.dumps(doc))
    return doc


def _make_replayed(d: Path) -> None:
    for name in ("turn_35_-12.asc.gz", "acceleration.log.gz"):
        shutil.copy(LOGS / "real" / name, d / name)
    _params_document(d / "fit.json")
    assert main(["report", str(d / "turn_35_-12.asc.gz"), str(d / "acceleration.log.gz"), "-o", str(d / "out" / "r.html"),
                 "--params", str(d / "fit.json"), "--pdf", "-q"]) == 0


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    """Two real logs without a manifest (so: real), twins simulated from the true
    parameters (made once per run for every worker)."""
    d = made_once(tmp_path_factory, "report-replayed", _make_replayed)
    out = d / "out" / "r.html"
    return {"html": out, "parsed": parse_report(out), "doc": json.loads((d / "fit.json").read_text()), "dir": d}


def test_twins_simulated_with_the_true_parameters_pass(replayed):
    p = replayed["parsed"]
    assert [re.sub(r"^\d+ ", "", h) for h in p.h2] == REPLAY_SECTIONS
    rows = table_dicts(p.tables["summary-checks"])
    assert len(rows) == 10 and all(r["result"] == "PASS" for r in rows), rows
    t = _figure(p.tables["turn-turn_35_-12-figures"], "heading RMSE after alignment")
    assert float(t["difference"]) < 0.5  # only the sensor noise of the real log is left
    radius = _figure(p.tables["turn-turn_35_-12-figures"], "turn radius (antenna)")
    assert abs(float(radius["difference"])) < 0.01
    # The params file's lever arm gives the rear-axle radius, as `gtrac-id metrics --params` computes it.
    from gtrac_id.analysis.metrics import log_metrics

    rear = _figure(p.tables["turn-turn_35_-12-figures"], "turn radius (rear-axle centre)")
    e = log_metrics(replayed["dir"] / "turn_35_-12.asc.gz", params=replayed["dir"] / "fit.json")
    assert _close(rear["real"], e["rear_axle_turn_radius_m"], 3)
    acc = p.tables["frame-accounting"]
    assert sum("(simulated)" in r[1] for r in acc["rows"]) == 2


def test_params_section_shows_the_file(replayed):
    p, doc = replayed["parsed"], replayed["doc"]
    params = {r["parameter"]: r for r in table_dicts(p.tables["parameters"])}
    for name, entry in doc["parameters"].items():
        assert float(params[name]["value"]) == pytest.approx(entry["value"], rel=1e-4)
        if entry["std"] is not None:
            assert float(params[name]["std"]) == pytest.approx(entry["std"], rel=1e-4)
            assert float(params[name]["std (%)"]) == pytest.approx(100 * entry["std"] / entry["value"], abs=0.006)
    corr = table_dicts(p.tables["correlations"])
    assert (corr[0]["parameter"], corr[0]["parameter 2"], corr[0]["correlation"]) == ("mass_kg", "yaw_inertia_kgm2",
                                                                                     "0.970")
    assert corr[1]["correlation"] == "-0.620"
    html = replayed["html"].read_text()
    assert "steer_deadband_deg: the data hardly excite it" in html
    assert "mass_kg and yaw_inertia_kgm2 are correlated by 0.970" in html
    assert "yaw_inertia_kgm2: std 5000.0 is 59.5 % of the value: poorly identified" in html
    assert 'id="correlation"' in html and 'id="fit-residuals"' in html
    assert table_dicts(p.tables["fit-rmse"]) == [{"channel": "yaw_rate_dps", "RMSE": "0.41000"}]
    rms = {(r["test"], r["channel"]): float(r["RMS"]) for r in table_dicts(p.tables["replay-rmse"])}
    assert rms[("turn_35_-12", "yaw rate (deg/s)")] < 0.1  # the noise of VDC2's yaw rate, 0.05 deg/s
    assert rms[("turn_35_-12", "front axle angle (deg)")] < 0.1


def test_wrong_parameters_fail(tmp_path):
    """The same log replayed with the model's default parameters: the time to 90 % fails."""
    shutil.copy(LOGS / "real" / "acceleration.log.gz", tmp_path / "acc.log.gz")
    (tmp_path / "defaults.json").write_text(json.dumps({"schema": "gtrac-id/params/1", "parameters": {}}))
    out = tmp_path / "r.html"
    assert main(["report", str(tmp_path / "acc.log.gz"), "-o", str(out), "--params", str(tmp_path / "defaults.json"),
                 "--tolerance", "engine_speed_pct=0.5", "-q"]) == 0
    rows = {r["figure"]: r for r in table_dicts(parse_report(out).tables["summary-checks"])}
    assert rows["time to 90 % top speed (ground)"]["result"] == "FAIL"
    assert float(rows["time to 90 % top speed (ground)"]["difference"]) < -1.0  # the defaults accelerate faster
    assert rows["time to 90 % top speed (ground)"]["tolerance"] == "0.5 s"
    assert rows["lowest engine speed"]["tolerance"] == "0.5 %"
    tol = {r["tolerance"]: r for r in table_dicts(parse_report(out).tables["tolerances"])}
    assert tol["engine_speed_pct"]["value"] == "0.5" and tol["engine_speed_pct"]["source"] == "set"


def test_tolerance_rules_closed_form():
    from gtrac_id.report.tolerances import comparison_checks, resolve_tolerances

    tol = resolve_tolerances({"radius_pct": 5})
    c = {"test": "turn", "name": "t", "heading_rmse_deg": 2.5,
         "table1": [{"axle": "front", "real_mean_deg": 30.0, "twin_mean_deg": 30.25, "difference_deg": 0.25,
                     "difference_pct": 0.8333},
                    {"axle": "rear", "real_mean_deg": 0.02, "twin_mean_deg": 0.11, "difference_deg": 0.09,
                     "difference_pct": 450.0}],
         "figures": {"turn_radius_m": {"real": 10.0, "twin": 10.6, "difference": 0.6, "difference_pct": 6.0},
                     "crab_angle_deg": {"real": None, "twin": None}}}
    got = {k.figure: k for k in comparison_checks(c, tol)}
    assert got["front axle mean"].passed and got["front axle mean"].ratio == pytest.approx(0.25 / 0.3)
    assert got["rear axle mean"].passed and got["rear axle mean"].ratio == pytest.approx(0.9)  # 0.1 deg bound
    assert not got["turn radius"].passed and got["turn radius"].ratio == pytest.approx(1.2)
    assert not got["heading RMSE"].passed and got["heading RMSE"].ratio == pytest.approx(1.25)


@pytest.mark.parametrize("args, message", [
    (["--tolerance", "radius=2"], "unknown tolerance"),
    (["--tolerance", "radius_pct=-1"], "must be a finite number >= 0"),
    (["--tolerance", "radius_pct"], "is not NAME=VALUE"),
])
def test_bad_tolerance_is_one_line(tmp_path, capsys, args, message):
    assert main(["report", str(LOGS / "twin" / "turn_20_0.blf"), "-o", str(tmp_path / "r.html"), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --tolerance") and message in err[0]


def test_bad_output_and_missing_log(tmp_path, capsys):
    assert main(["report", str(LOGS / "twin" / "turn_20_0.blf"), "-o", str(tmp_path / "r.pdf")]) == 2
    assert "must be an .html file" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "nope.blf"), "-o", str(tmp_path / "r.html")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "nope.blf" in err and len(err.splitlines()) == 1


def test_example_report_is_current():
    """reports/ holds the example report of logs/ (HTML and PDF)."""
    html = REPO / "reports" / "validation.html"
    if not html.exists():
        pytest.skip("reports/validation.html not written yet (see the README's command)")
    p = parse_report(html)
    assert [re.sub(r"^\d+ ", "", h) for h in p.h2] == SECTIONS
    assert (REPO / "reports" / "validation.pdf").exists()


def test_html_renders_in_chromium_without_console_errors(suite, tmp_path):
    """Headless Chromium (Debian's package) loads the report: no console error, no request
    off the machine, every figure decoded."""
    from report_helpers import CHROMIUM, chromium_render

    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} not installed (Debian package 'chromium'): the browser check needs it")
    seen = chromium_render(suite["html"], tmp_path / "profile")
    assert seen["errors"] == []
    assert seen["requests"] == []
    page = seen["page"]
    assert page["title"] == "G-trac digital twin validation report"
    assert page["images"] == len(suite["parsed"].images) and page["broken"] == 0
    assert page["tables"] == suite["html"].read_text().count("<table") and [re.sub(r"^\d+ ", "", h) for h in page["h2"]] == SECTIONS
    assert page["height"] > 10000  # laid out, not an empty or collapsed page


def test_chromium_check_sees_console_errors(tmp_path):
    """The check can fail: a page with a script error and a broken image is caught."""
    from report_helpers import CHROMIUM, chromium_render

    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} not installed (Debian package 'chromium'): the browser check needs it")
    bad = tmp_path / "bad.html"
    bad.write_text("<!DOCTYPE html><html><head><title>x</title></head><body><img src='missing.png'>"
                   "<script>console.error('boom'); undefined_function();</script></body></html>")
    seen = chromium_render(bad, tmp_path / "profile")
    text = " ".join(seen["errors"])
    assert "boom" in text and "undefined_function" in text and seen["page"]["broken"] == 1
