"""The manifest reader: entries, path matching, window overrides and one-line errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from gtrac_id.errors import UsageError
from gtrac_id.manifest import find_manifest, load_manifest

LOGS = Path(__file__).resolve().parents[1] / "logs"

MANIFEST = """\
schema: gtrac-id/manifest/1
true_parameters: {mass_kg: 5300}
logs:
- log: real/a.log
  kind: real
  test: turn_20_0
  test_kind: turn
  setpoints: {front_deg: 20, rear_deg: 0, speed_mps: 1.5}
  window_s: [10, 70.5]
  operator: someone
- log: twin/a.blf
  kind: twin
"""


def _write(tmp_path: Path, text: str = MANIFEST) -> Path:
    (tmp_path / "real").mkdir()
    (tmp_path / "twin").mkdir()
    (tmp_path / "real" / "a.log").write_text("")
    (tmp_path / "twin" / "a.blf").write_bytes(b"")
    path = tmp_path / "manifest.yaml"
    path.write_text(text)
    return path


def test_entries_are_parsed_and_resolved_against_the_manifest_folder(tmp_path):
    m = load_manifest(_write(tmp_path))
    assert m.true_parameters == {"mass_kg": 5300.0}
    real = m.entry_for(tmp_path / "real" / ".." / "real" / "a.log")
    assert real is not None
    assert (real.kind, real.test, real.test_kind) == ("real", "turn_20_0", "turn")
    assert real.setpoints == {"front_deg": 20.0, "rear_deg": 0.0, "speed_mps": 1.5}
    assert real.window_s == (10.0, 70.5)
    assert real.extra == {"operator": "someone"}
    assert m.entry_for(tmp_path / "twin" / "a.blf").kind == "twin"
    assert m.entry_for(tmp_path / "other.log") is None
    assert m.logs("real") == [tmp_path / "real" / "a.log"]


def test_find_manifest_for_folders_and_listed_files(tmp_path):
    path = _write(tmp_path)
    assert find_manifest([tmp_path]) == path
    assert find_manifest([tmp_path / "real" / "a.log"]).resolve() == path.resolve()
    unlisted = tmp_path / "real" / "b.log"
    unlisted.write_text("")
    assert find_manifest([unlisted]) is None


@pytest.mark.parametrize(
    "text, problem",
    [
        ("logs: 3\n", "not a manifest"),
        ("schema: other/1\nlogs: []\n", "unsupported manifest schema"),
        ("logs:\n- kind: real\n", "has no 'log' path"),
        ("logs:\n- log: a.log\n  kind: simulated\n", "kind 'simulated'"),
        ("logs:\n- log: a.log\n  window_s: [5, 2]\n", "is not after start"),
        ("logs:\n- log: a.log\n  window_s: five\n", "window_s must be"),
        ("logs: [\n", "not a valid manifest"),
    ],
)
def test_bad_manifests_are_one_line_errors_naming_the_file(tmp_path, text, problem):
    path = tmp_path / "manifest.yaml"
    path.write_text(text)
    with pytest.raises(UsageError) as info:
        load_manifest(path)
    message = str(info.value)
    assert message.startswith(str(path)) and problem in message and "\n" not in message


def test_the_sample_suite_manifest_lists_every_log_it_holds():
    m = load_manifest(LOGS / "manifest.yaml")
    assert len(m.logs("real")) == len(m.logs("twin")) == 8
    assert all(p.is_file() for p in m.logs())
    assert "mass_kg" in m.true_parameters
