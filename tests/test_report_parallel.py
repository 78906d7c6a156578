"""``gtrac-id report --params``: twins simulated on the fly run through the runner
(--jobs), with the very same HTML as one after another."""

from __future__ import annotations

import shutil

import pytest

from gtrac_id.cli import main
from gtrac_id.errors import UsageError
from gtrac_id.fleet.runner import Runner
from report_helpers import LOGS, parse_report, table_dicts


def test_twins_simulated_in_parallel_give_the_same_report(tmp_path, monkeypatch):
    d = tmp_path / "logs"
    d.mkdir()
    for name in ("acc_a.log.gz", "acc_b.log.gz"):  # two real logs, no manifest, no twin
        shutil.copy(LOGS / "real" / "acceleration.log.gz", d / name)
    params = LOGS / "real" / "params_used.json"
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1790000000")
    calls: list[tuple[str, int | None, int]] = []
    original = Runner.map

    def spy(self, func, paths, *, desc="logs"):
        calls.append((desc, self.jobs, len(paths)))
        return original(self, func, paths, desc=desc)

    monkeypatch.setattr(Runner, "map", spy)
    html = {}
    for jobs in ("1", "2"):
        out = tmp_path / f"j{jobs}.html"
        assert main(["report", str(d), "-o", str(out), "--params", str(params), "--jobs", jobs, "-q"]) == 0
        html[jobs] = out.read_bytes()
    assert ("simulating twins", 2, 2) in calls and ("simulating twins", 1, 2) in calls
    assert html["1"] == html["2"]
    assert b"made 2026-09-21 " in html["1"] and b"UTC" in html["1"]  # SOURCE_DATE_EPOCH
    parsed = parse_report(tmp_path / "j2.html")
    acc = parsed.tables["frame-accounting"]
    assert sum("(simulated)" in r[1] for r in acc["rows"]) == 2
    # The true parameters replayed: every check of both twins passes.
    rows = table_dicts(parsed.tables["summary-checks"])
    assert rows and all(r["result"] == "PASS" for r in rows), rows


def test_bad_source_date_epoch(tmp_path, monkeypatch):
    from gtrac_id.report.build import _created

    monkeypatch.setenv("SOURCE_DATE_EPOCH", "yesterday")
    with pytest.raises(UsageError, match="SOURCE_DATE_EPOCH"):
        _created()
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "0")
    assert _created() == "1970-01-01 00:00 UTC"
