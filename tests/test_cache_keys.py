"""The decode cache's key: a known log is recognised by its identity and three sampled
blocks, not by reading all of it; a changed log is hashed again; a hit's output is a
kernel copy that is a file of its own."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from scale_helpers import write_synthetic

import gtrac_id.fleet.cache_keys as cache_keys
from gtrac_id.decoding.pipeline import decode_to_file
from gtrac_id.fleet.cache import DecodeCache
from gtrac_id.fleet.cache_keys import SAMPLE_BLOCK, copy_file, file_identity, readable_parquet, sampled_digest


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    return write_synthetic(tmp_path_factory.mktemp("cache_keys_src") / "drive.log", duration_s=15.0)


@pytest.fixture
def log(source, tmp_path) -> Path:
    (tmp_path / "logs").mkdir()
    return Path(shutil.copy2(source, tmp_path / "logs" / "drive.log"))


@pytest.fixture
def hashed(monkeypatch) -> list:
    """The files hashed whole, in order."""
    calls: list = []
    real = cache_keys.content_hash

    def counting(path):
        calls.append(Path(path))
        return real(path)

    monkeypatch.setattr(cache_keys, "content_hash", counting)
    return calls


def test_a_known_log_is_not_read_whole_again(log, tmp_path, hashed):
    root = tmp_path / "cache"
    DecodeCache(root).decode_to_file(log, tmp_path / "a.parquet")
    assert hashed == [log]
    warm = DecodeCache(root)  # a new run: only the record and the three sampled blocks
    warm.decode_to_file(log, tmp_path / "b.parquet")
    assert hashed == [log] and warm.hits == 1 and warm.misses == 0
    assert (tmp_path / "a.parquet").read_bytes() == (tmp_path / "b.parquet").read_bytes()


def test_a_log_rewritten_in_place_with_its_old_size_and_mtime_misses(log, tmp_path, hashed):
    root = tmp_path / "cache"
    DecodeCache(root).decode_to_file(log, tmp_path / "a.parquet")
    st = log.stat()
    data = bytearray(log.read_bytes())
    mid = len(data) // 2
    # one digit changed in the middle of the log, outside the sampled blocks
    i = next(j for j in range(mid + SAMPLE_BLOCK, len(data) - SAMPLE_BLOCK) if data[j:j + 1].isdigit())
    data[i] = ord("1") if data[i] != ord("1") else ord("2")
    assert len(data) > 3 * SAMPLE_BLOCK
    with open(log, "r+b") as f:  # in place: the same inode
        f.write(data)
    os.utime(log, ns=(st.st_atime_ns, st.st_mtime_ns))  # the old mtime back (the ctime moves)
    assert log.stat().st_size == st.st_size and log.stat().st_mtime_ns == st.st_mtime_ns
    warm = DecodeCache(root)
    warm.decode_to_file(log, tmp_path / "b.parquet")
    assert hashed == [log, log] and warm.misses == 1
    decode_to_file(log, tmp_path / "ref.parquet")
    assert (tmp_path / "b.parquet").read_bytes() == (tmp_path / "ref.parquet").read_bytes()


def test_a_stale_record_whose_blocks_differ_is_not_trusted(log, tmp_path, hashed, monkeypatch):
    """Even under the same identity (a file system without ctime), other sampled blocks
    mean another content."""
    root = tmp_path / "cache"
    DecodeCache(root).decode_to_file(log, tmp_path / "a.parquet")
    ident = file_identity(log)
    data = bytearray(log.read_bytes())
    data[-2] = ord("0") if data[-2] != ord("0") else ord("1")  # in the last block
    log.write_bytes(bytes(data))
    monkeypatch.setattr(cache_keys, "file_identity", lambda path, st=None: ident)  # as if nothing showed
    warm = DecodeCache(root)
    warm.channels_key(log)
    assert hashed == [log, log]


def test_a_copied_log_is_hashed_once_then_hits_the_same_entry(log, tmp_path, hashed):
    root = tmp_path / "cache"
    DecodeCache(root).decode_to_file(log, tmp_path / "a.parquet")
    copy = Path(shutil.copy2(log, tmp_path / "copy.log"))
    c = DecodeCache(root)
    c.decode_to_file(copy, tmp_path / "b.parquet")
    assert c.hits == 1 and hashed == [log, copy]
    DecodeCache(root).decode_to_file(copy, tmp_path / "c.parquet")
    assert hashed == [log, copy]
    assert (tmp_path / "a.parquet").read_bytes() == (tmp_path / "b.parquet").read_bytes() \
        == (tmp_path / "c.parquet").read_bytes()


def test_a_damaged_record_is_a_full_hash(log, tmp_path, hashed):
    root = tmp_path / "cache"
    cache = DecodeCache(root)
    key = cache.channels_key(log)
    for record in (root / "files").rglob("*.json"):
        record.write_text("{not json")
    assert DecodeCache(root).channels_key(log) == key
    assert hashed == [log, log]


def test_has_channels(log, tmp_path, hashed):
    """A look-up never hashes a log it has not seen (the decode after it does, once)."""
    cache = DecodeCache(tmp_path / "cache")
    assert not cache.has_channels(log) and hashed == []
    cache.channels(log)
    assert len(hashed) == 1
    assert DecodeCache(tmp_path / "cache").has_channels(log) and len(hashed) == 1


def test_sampled_digest_small_and_large(tmp_path):
    small = tmp_path / "small"
    small.write_bytes(b"x" * 100)
    assert sampled_digest(small, 100) != sampled_digest(small, 101)  # the size is part of it
    big = tmp_path / "big"
    body = bytearray(os.urandom(5 * SAMPLE_BLOCK))
    big.write_bytes(bytes(body))
    d = sampled_digest(big, len(body))
    body[SAMPLE_BLOCK + 10] ^= 1  # between the first and the middle block: unseen
    big.write_bytes(bytes(body))
    assert sampled_digest(big, len(body)) == d
    body[len(body) // 2] ^= 1  # in the middle block
    big.write_bytes(bytes(body))
    assert sampled_digest(big, len(body)) != d


@pytest.mark.parametrize("kernel", [True, False])
def test_copy_file_is_exact_and_a_file_of_its_own(tmp_path, monkeypatch, kernel):
    if not kernel:
        monkeypatch.delattr(os, "copy_file_range", raising=False)
        monkeypatch.delattr(os, "sendfile", raising=False)
    src = tmp_path / "src"
    src.write_bytes(os.urandom(3 * (1 << 20) + 17))
    dst = tmp_path / "dst"
    fd = os.open(dst, os.O_WRONLY | os.O_CREAT | os.O_EXCL)
    try:
        with open(src, "rb") as f:
            copy_file(f, fd)
    finally:
        os.close(fd)
    assert dst.read_bytes() == src.read_bytes()
    assert not os.path.samefile(src, dst) and os.stat(src).st_nlink == 1


def test_the_versions_in_the_key_are_those_the_modules_report():
    """The key names numpy and pyarrow by their metadata (no import): the same versions."""
    import numpy
    import pyarrow

    assert cache_keys.installed_version("numpy") == numpy.__version__
    assert cache_keys.installed_version("pyarrow") == pyarrow.__version__


def test_readable_parquet_tells_a_whole_table_from_a_damaged_one(log, tmp_path):
    table, _ = DecodeCache(tmp_path / "cache").channels(log)
    assert readable_parquet(table)
    data = table.read_bytes()
    for name, damaged in [("truncated", data[: len(data) // 2]), ("no tail", data[:-1]), ("empty", b""),
                          ("other bytes", b"x" * len(data)), ("footer too long", data[:-8] + b"\xff\xff\xff\x7fPAR1")]:
        bad = tmp_path / name
        bad.write_bytes(damaged)
        assert not readable_parquet(bad), name
    assert not readable_parquet(tmp_path / "missing")


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """The real entry point, with Python's import log on stderr (``-X importtime``)."""
    env = {**os.environ, "PYTHONPROFILEIMPORTTIME": "1"}
    exe = Path(sys.executable).with_name("gtrac-id")
    return subprocess.run([str(exe), *args], capture_output=True, text=True, cwd=cwd, env=env, timeout=600)


def _imported(stderr: str) -> set[str]:
    return {line.rsplit("|", 1)[1].strip() for line in stderr.splitlines() if line.startswith("import time:")}


def test_a_warm_decode_imports_no_numpy_and_writes_the_same_files(source, tmp_path):
    """Every log in the cache: the outputs are copies, made without numpy, pyarrow or the
    decode path, the same bytes and summary as the cold run's.  A log added to the folder
    is decoded (and then numpy is imported), the others still copied."""
    logs = tmp_path / "logs"
    logs.mkdir()
    shutil.copy2(source, logs / "a.log")
    write_synthetic(logs / "b.blf", duration_s=6.0)
    runs = {}
    for name in ("cold", "warm"):
        r = _cli("decode", "logs", "-o", name, "--cache", "cache", "--summary-json", f"{name}.json", "-q",
                 cwd=tmp_path)
        assert r.returncode == 0, r.stderr[-2000:]
        runs[name] = _imported(r.stderr)
    assert {"numpy", "pyarrow"} <= runs["cold"]
    assert not {m for m in runs["warm"] if m.split(".")[0] in ("numpy", "pyarrow")}, "the warm run imported them"
    assert not {m for m in runs["warm"] if m.startswith(("gtrac_id.decoding.pipeline", "gtrac_id.fleet.tasks"))}
    for out in ("a.parquet", "b.parquet"):
        assert (tmp_path / "cold" / out).read_bytes() == (tmp_path / "warm" / out).read_bytes()
    assert (tmp_path / "cold.json").read_bytes() == (tmp_path / "warm.json").read_bytes()

    write_synthetic(logs / "c.log", duration_s=4.0)  # a new log: decoded; a, b: copies
    r = _cli("decode", "logs", "-o", "mixed", "--cache", "cache", "--summary-json", "mixed.json", "-q",
             "--jobs", "1", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "numpy" in _imported(r.stderr)
    ref = _cli("decode", "logs", "-o", "ref", "--summary-json", "ref.json", "-q", "--jobs", "1", cwd=tmp_path)
    assert ref.returncode == 0, ref.stderr[-2000:]
    for out in ("a.parquet", "b.parquet", "c.parquet"):
        assert (tmp_path / "mixed" / out).read_bytes() == (tmp_path / "ref" / out).read_bytes()
    assert (tmp_path / "mixed.json").read_bytes() == (tmp_path / "ref.json").read_bytes()


def test_a_warm_decode_of_a_moved_log_still_hits(source, tmp_path):
    """A log the cache has no record of under its new identity (moved): the quick look-up
    does not hash it, the decode path does, once, and finds its entry."""
    (tmp_path / "logs").mkdir()
    shutil.copy2(source, tmp_path / "logs" / "a.log")
    assert _cli("decode", "logs", "-o", "cold", "--cache", "cache", "-q", cwd=tmp_path).returncode == 0
    (tmp_path / "moved").mkdir()
    os.replace(tmp_path / "logs" / "a.log", tmp_path / "moved" / "a.log")
    r = _cli("decode", "moved", "-o", "warm", "--cache", "cache", "-q", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "cold" / "a.parquet").read_bytes() == (tmp_path / "warm" / "a.parquet").read_bytes()
    entries = list((tmp_path / "cache" / "channels").rglob("*.parquet"))
    assert len(entries) == 1  # no second entry: the moved log hit the first
