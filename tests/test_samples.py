"""The sample suite in logs/: what the manifest says is what the logs hold."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from gtrac_id.model import load_params
from gtrac_id.model.scenarios import get_scenario, scenario_names
from gtrac_id.sim.samples import REAL_PARAMS

LOGS = Path(__file__).resolve().parents[1] / "logs"


@pytest.fixture(scope="module")
def manifest():
    return yaml.safe_load((LOGS / "manifest.yaml").read_text())


def test_every_scenario_has_a_twin_and_a_real_log(manifest):
    entries = manifest["logs"]
    for kind in ("twin", "real"):
        tests = [e["test"] for e in entries if e["kind"] == kind]
        assert sorted(tests) == sorted(scenario_names())
    for e in entries:
        assert (LOGS / e["log"]).is_file(), e["log"]
        sc = get_scenario(e["test"])
        assert e["setpoints"]["front_deg"] == sc.setpoints.front_deg
        assert e["setpoints"]["rear_deg"] == sc.setpoints.rear_deg
    formats = {Path(e["log"]).name.split(".", 1)[1] for e in entries if e["kind"] == "real"}
    assert formats == {"log.gz", "asc.gz", "blf"}
    assert sum(f.stat().st_size for f in LOGS.rglob("*") if f.is_file()) < 8e6


def test_the_manifest_records_the_parameters_that_made_the_real_logs(manifest):
    used = load_params(LOGS / "real" / "params_used.json").params
    for name, value in REAL_PARAMS.items():
        assert getattr(used, name) == value == manifest["true_parameters"][name]
    assert used.yaw_inertia_kgm2 == manifest["true_parameters"]["yaw_inertia_kgm2"]


def test_real_logs_show_their_dropped_messages_and_twins_none(manifest):
    from gtrac_id.decoding.pipeline import ChannelStream

    for e in manifest["logs"]:
        if e["test"] != "turn_35_-12":
            continue
        stream = ChannelStream(LOGS / e["log"])
        for _ in stream:
            pass
        s = stream.summary
        dropped = sum(m["dropped_frames"] for m in s["messages"])
        assert s["malformed_records"] == 0 and s["unknown_frames"] == 0
        assert (dropped > 0) if e["kind"] == "real" else (dropped == 0)
