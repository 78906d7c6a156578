"""Hostile log files made on the spot, for tests/test_hostile_inputs.py and
benchmarks/hostile.py: long and endless lines, gzip and BLF decompression bombs.

Everything is written in pieces (a compressor fed 1 MiB at a time, sparse files for the
plain-text giants), so making a file of a 1 GiB line costs neither 1 GiB of memory nor
of disk.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

#: One EEC1 frame (PGN 61444 from SA 0x00) in candump form, at ``t`` s.
CANDUMP_LINE = b"(%d.%06d) can0 0CF00400#FFFFFF6019FFFFFF\n"

_PIECE = 1 << 20
_OBJ_BASE = struct.Struct("<4sHHLL")  # signature, header size, header version, object size, type
_CONTAINER = struct.Struct("<H6xL4x")  # compression method, uncompressed size
_OBJ_V1 = struct.Struct("<LHHQ")  # flags (2: ns), client index, object version, timestamp
_CAN_MSG = struct.Struct("<HBBL8s")  # channel, flags, dlc, id, data
CAN_OBJECT_BYTES = _OBJ_BASE.size + _OBJ_V1.size + _CAN_MSG.size  # 48


def good_candump(frames: int, t0_s: int = 1700000000) -> bytes:
    """``frames`` EEC1 frames 10 ms apart, from ``t0_s`` (epoch seconds), as candump text."""
    return b"".join(CANDUMP_LINE % (t0_s + i // 100, (i % 100) * 10000) for i in range(frames))


def _gzip_pieces(path: Path, pieces, level: int = 6) -> Path:
    """Write the gzip stream of the byte strings ``pieces`` (an iterable) to ``path``."""
    comp = zlib.compressobj(level, zlib.DEFLATED, 31)
    with open(path, "wb") as f:
        for piece in pieces:
            f.write(comp.compress(piece))
        f.write(comp.flush())
    return path


def _repeat(unit: bytes, total: int):
    """``unit`` repeated to ``total`` bytes (the last copy cut), in pieces of about 1 MiB."""
    block = unit * max(1, _PIECE // len(unit))
    left = total
    while left > 0:
        piece = block[:left]
        left -= len(piece)
        yield piece


def gzip_long_line(path: Path, line_bytes: int, good_frames: int = 1000) -> Path:
    """A gzipped candump: good frames, one line of ``line_bytes`` ``'0'`` characters, the
    good frames again (at later times)."""
    return _gzip_pieces(path, [good_candump(good_frames), *_repeat(b"0", line_bytes), b"\n",
                               good_candump(good_frames, 1700001000)])


def gzip_bomb(path: Path, inflated_bytes: int, good_frames: int = 1000) -> Path:
    """A gzipped candump of good frames, then one frame's line repeated to ``inflated_bytes``:
    every line a valid frame, the stream about 1000 times smaller than its content."""
    line = CANDUMP_LINE % (1700000100, 0)
    return _gzip_pieces(path, [good_candump(good_frames), *_repeat(line, inflated_bytes)], level=9)


def sparse_text(path: Path, head: bytes, hole_bytes: int, tail: bytes) -> Path:
    """``head``, ``hole_bytes`` NUL bytes (a hole: no disk used) and ``tail``, as a plain file."""
    with open(path, "wb") as f:
        f.write(head)
        f.seek(len(head) + hole_bytes)
        f.write(tail)
    return path


def can_object(t_ns: int, can_id: int = 0x8CF00400, data: bytes = b"\xff\xff\xff\x60\x19\xff\xff\xff",
               size: int = CAN_OBJECT_BYTES) -> bytes:
    """One BLF CAN_MESSAGE object (type 1, header version 1) at ``t_ns`` ns after the file's
    start, on channel 1; ``size`` is the object size it declares."""
    return (_OBJ_BASE.pack(b"LOBJ", 32, 1, size, 1) + _OBJ_V1.pack(2, 0, 0, t_ns)
            + _CAN_MSG.pack(1, 0, len(data), can_id, data))


def blf_container(payload: bytes, inflated_size: int) -> bytes:
    """A top-level LOG_CONTAINER (type 10) of the zlib stream ``payload``, then ``size % 4``
    padding bytes, as python-can writes (and reads) them."""
    size = _OBJ_BASE.size + _CONTAINER.size + len(payload)
    obj = _OBJ_BASE.pack(b"LOBJ", 16, 1, size, 10)
    return obj + _CONTAINER.pack(2, inflated_size & 0xFFFFFFFF) + payload + bytes(size % 4)


def deflate_repeated(unit: bytes, total: int) -> bytes:
    """The zlib stream of ``unit`` repeated to ``total`` bytes (made in pieces)."""
    comp = zlib.compressobj(9)
    return b"".join([*(comp.compress(p) for p in _repeat(unit, total)), comp.flush()])


def good_chunk(frames: int = 1000):
    """A FrameChunk of ``frames`` EEC1 frames 10 ms apart from 1700000000 s, on bus ``"1"``."""
    import numpy as np

    from gtrac_id.can.frames import FLAG_EXTENDED, FrameChunk

    data = np.tile(np.frombuffer(b"\xff\xff\xff\x60\x19\xff\xff\xff", np.uint8), (frames, 1))
    return FrameChunk(timestamp_s=1700000000 + 0.01 * np.arange(frames), can_id=np.full(frames, 0x0CF00400, np.uint32),
                      flags=np.full(frames, FLAG_EXTENDED, np.uint8), dlc=np.full(frames, 8, np.uint8), data=data,
                      channel=np.zeros(frames, np.int16), channels=("1",))


def good_log(path: Path, frames: int = 1000) -> Path:
    """A log of :func:`good_chunk` in the format of ``path``'s suffix (the project's writers)."""
    from gtrac_id.can.io import write_log

    write_log(path, good_chunk(frames))
    return path


def blf_with(path: Path, good: Path, *containers: bytes) -> Path:
    """The BLF ``good`` with ``containers`` (top-level objects, as bytes) appended."""
    with open(path, "wb") as f:
        f.write(good.read_bytes())
        for c in containers:
            f.write(c)
    return path


def blf_container_bomb(path: Path, good: Path, inflated_bytes: int) -> Path:
    """The BLF ``good`` and one container of CAN objects inflating to ``inflated_bytes``."""
    payload = deflate_repeated(can_object(0), inflated_bytes)
    return blf_with(path, good, blf_container(payload, inflated_bytes))


def blf_ratio_bomb(path: Path, good: Path, containers: int, inflated_bytes: int) -> Path:
    """The BLF ``good`` and ``containers`` containers of CAN objects, each inflating to
    ``inflated_bytes`` (each under the cap per container, together a bomb)."""
    payload = deflate_repeated(can_object(0), inflated_bytes)
    one = blf_container(payload, inflated_bytes)
    return blf_with(path, good, *([one] * containers))


#: Runs ``argv[2:]`` as its child and writes the child's peak RSS (KiB, the largest of it
#: and its own children, such as the decode's writer process) to the file ``argv[1]``.
_MEASURE = """
import resource, subprocess, sys
status = subprocess.run(sys.argv[2:]).returncode
with open(sys.argv[1], "w") as f:
    f.write(f"{status} {resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}")
"""

#: The checkout's command line (``python cli.py ...``, as ``gtrac-id ...``).
CLI = Path(__file__).resolve().parents[1] / "cli.py"


class Measured:
    """A finished command: ``status`` (exit status), ``stdout``, ``stderr`` (str),
    ``peak_mib`` (its peak resident memory, MiB) and ``seconds`` (wall clock)."""

    def __init__(self, status: int, stdout: str, stderr: str, peak_mib: float, seconds: float) -> None:
        self.status = status
        self.stdout = stdout
        self.stderr = stderr
        self.peak_mib = peak_mib
        self.seconds = seconds


def run_measured(*args: str, report: Path) -> Measured:
    """Run ``gtrac-id ARGS`` (the checkout's ``cli.py``) in a fresh process and measure it.

    Parameters
    ----------
    *args : str
        The command line after ``gtrac-id``.
    report : Path
        A scratch file for the measuring process's figures.

    Returns
    -------
    Measured
    """
    import subprocess
    import sys
    import time

    t = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", _MEASURE, str(report), sys.executable, str(CLI), *args],
                          capture_output=True, text=True, timeout=600)
    seconds = time.perf_counter() - t
    status, peak_kib = report.read_text().split()
    return Measured(int(status), done.stdout, done.stderr, int(peak_kib) / 1024, seconds)
