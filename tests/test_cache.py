"""The decode cache: hits give the very bytes of a fresh decode, and every change that
changes the output (content, tool version, DBC, options) misses."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import gtrac_id
import gtrac_id.decoding.pipeline
from gtrac_id.analysis.logdata import read_log_data
from gtrac_id.fleet.cache import DecodeCache, code_fingerprint, content_hash
from gtrac_id.cli import main
from gtrac_id.decoding.pipeline import ChannelStream, DecodeOptions, decode_to_file
from gtrac_id.report.collect import decode_summary
from gtrac_id.ident.experiments import load_experiment
from gtrac_id.sim.logs import REPLAY_SIGNALS
from retiming import Retiming, retime
from scale_helpers import write_synthetic

EEC1_USER_DBC = (
    'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: ECU\n\n'
    "BO_ 2364540158 EEC1: 8 ECU\n"
    ' SG_ EngSpeed : 24|8@1+ (1,0) [0|250] "rpm" Vector__XXX\n\n'
    'BA_DEF_  "ProtocolType" STRING ;\nBA_DEF_ BO_  "VFrameFormat" ENUM  "StandardCAN","ExtendedCAN","reserved","J1939PG";\n'
    'BA_DEF_DEF_  "ProtocolType" "J1939";\nBA_DEF_DEF_  "VFrameFormat" "J1939PG";\n'
    'BA_ "ProtocolType" "J1939";\nBA_ "VFrameFormat" BO_ 2364540158 3;\n'
)


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    return write_synthetic(tmp_path_factory.mktemp("cache_src") / "drive.log", duration_s=15.0)


@pytest.fixture
def log(source, tmp_path) -> Path:
    """A private copy (tests change it)."""
    (tmp_path / "logs").mkdir()
    return Path(shutil.copy2(source, tmp_path / "logs" / "drive.log"))


@pytest.fixture(autouse=True)
def fresh_fingerprint():
    code_fingerprint.cache_clear()
    yield
    code_fingerprint.cache_clear()


def _no_decoding(monkeypatch):
    """Make any decode of a log fail: what runs afterwards must come from the cache."""
    def refuse(*a, **k):
        raise AssertionError("decoded although the cache holds the log")

    monkeypatch.setattr(gtrac_id.decoding.pipeline, "ChannelStream", refuse)
    monkeypatch.setattr(gtrac_id.decoding.pipeline, "decode_to_file", refuse)
    import gtrac_id.analysis.logdata as logdata
    import gtrac_id.sim.logs as sim_logs

    monkeypatch.setattr(logdata, "read_log_data", refuse)
    monkeypatch.setattr(sim_logs, "read_log_data", refuse)


@pytest.mark.parametrize("name, kw", [
    ("native.parquet", {}),
    ("zstd.parquet", {"compression": "zstd"}),
    ("grid.parquet", {"rate_hz": 10.0}),
    ("table.csv", {}),
])
def test_a_hit_writes_the_bytes_of_a_fresh_decode(log, tmp_path, monkeypatch, name, kw):
    cache = DecodeCache(tmp_path / "cache")
    fresh = tmp_path / f"fresh_{name}"
    expected = decode_to_file(log, fresh, **kw)
    first = cache.decode_to_file(log, tmp_path / f"miss_{name}", **kw)
    assert (cache.hits, cache.misses) == (0, 1)
    _no_decoding(monkeypatch)
    second = cache.decode_to_file(log, tmp_path / f"hit_{name}", **kw)
    assert (cache.hits, cache.misses) == (1, 1)
    for out in (tmp_path / f"miss_{name}", tmp_path / f"hit_{name}"):
        assert out.read_bytes() == fresh.read_bytes()
    assert first == second == json.loads(json.dumps(expected))
    # Never beside the inputs: the logs' folder holds the log alone.
    assert sorted(p.name for p in log.parent.iterdir()) == ["drive.log"]
    assert (tmp_path / "cache" / "CACHEDIR.TAG").read_text().startswith("Signature: 8a477f597d28d172789f06886806bc55")


def test_the_key_is_the_content_not_the_name_size_or_mtime(log, tmp_path):
    cache = DecodeCache(tmp_path / "cache")
    before = cache.decode_to_file(log, tmp_path / "a.parquet")
    # A copy elsewhere, under another name, is the same content: a hit.
    other = Path(shutil.copy(log, tmp_path / "elsewhere.log"))
    cache.decode_to_file(other, tmp_path / "b.parquet")
    assert (cache.hits, cache.misses) == (1, 1)
    # One hex digit of one EEC1 frame's engine speed (bytes 3-4) changed in place, size
    # and mtime kept: a miss.
    st = os.stat(log)
    text = log.read_text()
    line = next(x for x in text.splitlines() if "#" in x and x.split()[2].startswith("0CF00400#"))
    at = line.index("#") + 1 + 7  # the low nibble of byte 3
    new = line[:at] + ("0" if line[at] != "0" else "1") + line[at + 1:]
    log.write_text(text.replace(line, new, 1))
    os.utime(log, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert os.stat(log).st_size == st.st_size and os.stat(log).st_mtime_ns == st.st_mtime_ns
    fresh = cache.__class__(tmp_path / "cache")  # a new run: no memo of the old hash
    after = fresh.decode_to_file(log, tmp_path / "c.parquet")
    assert (fresh.hits, fresh.misses) == (0, 1)
    decode_to_file(log, tmp_path / "d.parquet")
    assert (tmp_path / "c.parquet").read_bytes() == (tmp_path / "d.parquet").read_bytes()
    assert (tmp_path / "c.parquet").read_bytes() != (tmp_path / "a.parquet").read_bytes()
    assert after["log"] == str(log) and before["frames"] == after["frames"]


def test_version_dbc_and_options_are_in_the_key(log, tmp_path, monkeypatch):
    cache = DecodeCache(tmp_path / "cache")
    base = cache.channels_key(log)
    cache.decode_to_file(log, tmp_path / "a.parquet")
    # Another tool version (or edited decode code): a miss.
    monkeypatch.setattr(gtrac_id, "__version__", "99.0.0")
    code_fingerprint.cache_clear()
    assert cache.channels_key(log) != base
    cache.decode_to_file(log, tmp_path / "b.parquet")
    assert cache.misses == 2
    monkeypatch.undo()
    code_fingerprint.cache_clear()
    assert cache.channels_key(log) == base
    # A user DBC, then the same DBC file with other content.
    dbc = tmp_path / "user.dbc"
    dbc.write_text(EEC1_USER_DBC)
    with_dbc = DecodeOptions(dbc=(dbc,))
    k1 = cache.channels_key(log, with_dbc)
    summary = cache.decode_to_file(log, tmp_path / "c.parquet", options=with_dbc)
    assert k1 != base and cache.misses == 3 and summary["frames"] > 0
    assert pd.read_parquet(tmp_path / "c.parquet")["engine_torque_pct"].isna().all()  # the user's EEC1
    dbc.write_text(EEC1_USER_DBC.replace("(1,0)", "(2,0)"))
    assert cache.channels_key(log, with_dbc) != k1
    # Options that change the output.
    assert cache.channels_key(log, DecodeOptions(sources={129025: 0x1C})) != base
    assert cache.channels_key(log, DecodeOptions(channel="can0")) != base
    assert cache.channels_key(log, DecodeOptions(chunk_frames=1000)) != base


def test_a_damaged_entry_is_a_miss_and_is_written_again(log, tmp_path):
    cache = DecodeCache(tmp_path / "cache")
    table, _ = cache.channels(log)
    table.write_bytes(table.read_bytes()[: table.stat().st_size // 2])
    again, _ = cache.channels(log)
    assert again == table and cache.misses == 2
    decode_to_file(log, tmp_path / "ref.parquet")
    assert table.read_bytes() == (tmp_path / "ref.parquet").read_bytes()


def test_log_data_and_summary_come_back_exactly(log, tmp_path, monkeypatch):
    cache = DecodeCache(tmp_path / "cache")
    ref = read_log_data(log)
    ref_summary = decode_summary(log)
    assert cache.summary(log) == json.loads(json.dumps(ref_summary))
    cache.log_data(log)
    assert cache.misses == 2
    _no_decoding(monkeypatch)
    data = cache.log_data(log)
    assert cache.summary(log) == json.loads(json.dumps(ref_summary))
    assert cache.hits == 2
    assert list(data.messages) == list(ref.messages)
    for pgn, msg in ref.messages.items():
        assert list(data.messages[pgn]) == list(msg)  # same keys, same order
        for k, v in msg.items():
            np.testing.assert_array_equal(data.messages[pgn][k], v, err_msg=f"{pgn} {k}")
    assert data.frame == ref.frame and data.time_span_s == ref.time_span_s and data.path == log


def test_cli_second_run_reads_the_cache(log, tmp_path, monkeypatch, capsys):
    folder = log.parent
    write_synthetic(folder / "second.blf", duration_s=6.0)
    cache = tmp_path / "cache"
    args = ["decode", str(folder), "-o", str(tmp_path / "o1"), "--cache", str(cache), "--jobs", "1",
            "--summary-json", str(tmp_path / "s1.json")]
    assert main(args) == 0
    out1 = capsys.readouterr().out
    m1 = tmp_path / "m1.json"
    assert main(["metrics", str(folder), "--no-manifest", "--json", str(m1), "--cache", str(cache), "--jobs", "1"]) == 0
    entries = sorted(p.relative_to(cache).as_posix().split("/")[0] for p in cache.rglob("*") if p.is_file())
    assert entries == ["CACHEDIR.TAG", "channels", "channels", "channels", "channels", "files", "files", "logdata", "logdata"]
    _no_decoding(monkeypatch)  # the second run over the folder decodes nothing
    assert main([*args[:3], str(tmp_path / "o2"), *args[4:-1], str(tmp_path / "s2.json")]) == 0
    assert capsys.readouterr().out == out1
    m2 = tmp_path / "m2.json"
    assert main(["metrics", str(folder), "--no-manifest", "--json", str(m2), "--cache", str(cache), "--jobs", "1"]) == 0
    assert m1.read_bytes() == m2.read_bytes()
    assert (tmp_path / "s1.json").read_bytes() == (tmp_path / "s2.json").read_bytes()
    for name in ("drive.parquet", "second.parquet"):
        assert (tmp_path / "o1" / name).read_bytes() == (tmp_path / "o2" / name).read_bytes()
    assert len(content_hash(log)) == 64


def test_summary_only_stream_is_what_the_cache_stores(log, tmp_path):
    stream = ChannelStream(log)
    for _ in stream.iter_parts():
        pass
    assert DecodeCache(tmp_path / "c").summary(log) == json.loads(json.dumps(stream.summary))


SAMPLE_LOG = Path(__file__).resolve().parents[1] / "logs" / "real" / "turn_35_-12.asc.gz"


def _same_experiment(a, b) -> None:
    assert [f.name for f in dataclasses.fields(a)] == [f.name for f in dataclasses.fields(b)]
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "channels":
            assert list(x) == list(y)
            for name in x:
                assert dataclasses.astuple(x[name])[0] == dataclasses.astuple(y[name])[0]
                np.testing.assert_array_equal(x[name].t, y[name].t, err_msg=name)
                np.testing.assert_array_equal(x[name].y, y[name].y, err_msg=name)
                assert (x[name].sigma, x[name].quantum) == (y[name].sigma, y[name].quantum), name
        elif isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        else:
            assert x == y, f.name


def test_the_fit_reads_its_logs_from_the_cache(tmp_path, monkeypatch):
    """A log as a USB logger stamps it (jitter, bursts, drops, 10 us ticks, a clock from
    zero): the experiment the fit reads from a cold and a warm cache is the one it decodes."""
    log = tmp_path / "turn.asc"
    retime(SAMPLE_LOG, log, Retiming(jitter_s=0.001, burst_max=4, drop_fraction=0.01, drop_run=5,
                                     quantum_s=1e-5, clock="zero", seed=3))
    ref = load_experiment(log)
    cache = DecodeCache(tmp_path / "cache")
    _same_experiment(load_experiment(log, cache=cache), ref)
    assert (cache.hits, cache.misses) == (0, 2)  # the channel table and the commands' samples
    _no_decoding(monkeypatch)
    _same_experiment(load_experiment(log, cache=cache), ref)
    assert (cache.hits, cache.misses) == (2, 2)
    # the metrics' selection and the replay's are separate entries of the same log
    assert cache.logdata_key(log) != cache.logdata_key(log, signals=REPLAY_SIGNALS)


def test_fit_cli_second_run_reads_the_cache(tmp_path, monkeypatch, capsys):
    log = tmp_path / "turn.asc.gz"
    shutil.copy(SAMPLE_LOG, log)
    args = ["fit", str(log), "--stages", "steering", "-q", "--jobs", "1", "--cache", str(tmp_path / "cache")]
    assert main([*args, "-o", str(tmp_path / "p1.json")]) == 0
    _no_decoding(monkeypatch)
    assert main([*args, "-o", str(tmp_path / "p2.json")]) == 0
    capsys.readouterr()
    p1, p2 = (json.loads((tmp_path / n).read_text())["parameters"] for n in ("p1.json", "p2.json"))
    assert p1 == p2 and p1
