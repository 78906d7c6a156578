"""The decode cache's key: a known log is recognised by its identity and three sampled
blocks, not by reading all of it; a changed log is hashed again; a hit's output is a
kernel copy that is a file of its own."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from scale_helpers import write_synthetic

import gtrac_id.fleet.cache as cache_mod
from gtrac_id.decoding.pipeline import decode_to_file
from gtrac_id.fleet.cache import (
    SAMPLE_BLOCK,
    DecodeCache,
    copy_file,
    file_identity,
    sampled_digest,
)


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
    real = cache_mod.content_hash

    def counting(path):
        calls.append(Path(path))
        return real(path)

    monkeypatch.setattr(cache_mod, "content_hash", counting)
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
    monkeypatch.setattr(cache_mod, "file_identity", lambda path, st=None: ident)  # as if nothing showed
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
