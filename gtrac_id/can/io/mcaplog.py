"""MCAP logs: rosbag2 ``can_msgs/msg/Frame`` messages, and gtrac-id's raw-frame export.

Reading (``mcap`` stream reader, so a truncated file and a gzip stream work):

* ``ros2msg`` messages whose schema is ``can_msgs/msg/Frame`` (any topic), decoded with
  ``mcap_ros2``: one record per message; time = ``header.stamp`` (sec + nanosec),
  channel = the topic name; ``is_rtr``/``is_extended``/``is_error`` -> flags; dlc
  bytes of ``data`` (dlc > 8 or a message that does not decode is malformed).
* the raw-frame export below: one record per frame it holds.
* every other message (other schemas, other encodings) is not a record.

Raw-frame export (written by :func:`write_mcap` with ``style="raw"``, the default):
topic ``/gtrac_id/can_frames``, schema name ``gtrac_id/RawFrames``, schema encoding
``""``, message encoding ``gtrac-id-raw-frames-1``.  Each message holds up to 4,096
frames, little-endian, columns one after another::

    4s   magic b"GTRF"
    u16  version (1)
    u16  width of the data rows (8 or 64)
    u32  n, the number of frames
    u16  length of the bus-name list, then that many bytes of UTF-8 JSON (a list of
         names; the channel column indexes it, -1 = no bus named)
    f64[n] timestamp_s, u32[n] can_id, u8[n] flags (frames.FLAG_*), u8[n] dlc,
    i16[n] channel, u8[n*width] data

log_time/publish_time = the first frame's time in ns (0 when negative or NaN).

A damaged or truncated file yields the messages before the damage and sets
``stopped`` on the last chunk.
"""

from __future__ import annotations

import json
import struct
from typing import Iterable, Iterator

import numpy as np

from gtrac_id.can.frames import (
    DEFAULT_CHUNK_FRAMES,
    FLAG_ERROR,
    FLAG_EXTENDED,
    FLAG_REMOTE,
    FrameChunk,
    concat_chunks,
)
from gtrac_id.can.io._common import ChunkBuilder, open_binary, quiet
from gtrac_id.outputs import atomic_output

__all__ = ["read_mcap", "write_mcap", "RAW_TOPIC", "RAW_ENCODING", "FRAME_MSGDEF"]

RAW_TOPIC = "/gtrac_id/can_frames"
RAW_SCHEMA = "gtrac_id/RawFrames"
RAW_ENCODING = "gtrac-id-raw-frames-1"
_RAW_HEAD = struct.Struct("<4sHHI")
_RAW_BATCH = 4096
_LOGGERS = ("mcap", "mcap_ros2")

FRAME_MSGDEF = """std_msgs/Header header
uint32 id
bool is_rtr
bool is_extended
bool is_error
uint8 dlc
uint8[8] data
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""


def _raw_decode(payload: bytes, names_seen) -> FrameChunk:
    magic, version, width, n = _RAW_HEAD.unpack_from(payload, 0)
    if magic != b"GTRF" or version != 1 or width not in (8, 64):
        raise ValueError("not a gtrac-id raw-frame message")
    pos = _RAW_HEAD.size
    (ln,) = struct.unpack_from("<H", payload, pos)
    pos += 2
    names = json.loads(payload[pos: pos + ln].decode("utf-8"))
    pos += ln
    need = n * (8 + 4 + 1 + 1 + 2 + width)
    if len(payload) - pos < need:
        raise ValueError("raw-frame message shorter than its frame count")
    buf = np.frombuffer(payload, np.uint8)

    def take(dtype, count):
        nonlocal pos
        a = np.frombuffer(buf, np.dtype(dtype), count, pos).copy()
        pos += a.nbytes
        return a

    ts = take("<f8", n)
    cid = take("<u4", n)
    flags = take("u1", n)
    dlc = take("u1", n)
    chan = take("<i2", n)
    data = take("u1", n * width).reshape(n, width)
    lut = np.array([names_seen.get(str(x)) for x in names] + [-1], np.int16)
    chan = lut[np.where((chan < 0) | (chan >= len(names)), len(names), chan)]
    return FrameChunk(timestamp_s=ts, can_id=cid.astype(np.uint32), flags=flags, dlc=dlc,
                      data=data, channel=chan, channels=names_seen.tuple, records=n)


def _next_message(it, f) -> tuple[tuple | None, str | None]:
    """The reader's next (schema, channel, message), or None at the end; with the reason
    the reading stopped where the file is truncated or damaged."""
    try:
        with quiet(*_LOGGERS):  # never across a yield: it changes global state
            return next(it), None
    except StopIteration:
        return None, None
    except Exception as exc:  # noqa: BLE001 - mcap raises several kinds
        try:
            where = f"at byte {f.tell()}"
        except (OSError, ValueError):
            where = "early"
        return None, f"stopped {where}: truncated or damaged MCAP ({type(exc).__name__}: {exc})"


def _is_ros_frame(schema, channel) -> bool:
    """A ROS 2 ``can_msgs/msg/Frame`` channel (CDR)."""
    return (schema is not None and channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
            and schema.name in ("can_msgs/msg/Frame", "can_msgs/Frame"))


def _ros_frame(dec, message) -> tuple[float, int, int, bytes, int]:
    """(timestamp, CAN id, flags, data, dlc) of a ``can_msgs/msg/Frame`` message;
    ValueError (or the decoder's error) for a bad one."""
    with quiet(*_LOGGERS):
        m = dec(message.data)
    dlc = int(m.dlc)
    flags = ((FLAG_EXTENDED if m.is_extended else 0)
             | (FLAG_REMOTE if m.is_rtr else 0)
             | (FLAG_ERROR if m.is_error else 0))
    if dlc > 8:
        raise ValueError("dlc over 8")
    data = b"" if m.is_rtr else bytes(m.data)[:dlc]
    if len(data) < dlc and not m.is_rtr:
        raise ValueError("fewer data bytes than dlc")
    ts = int(m.header.stamp.sec) + int(m.header.stamp.nanosec) * 1e-9
    return ts, int(m.id) & 0x1FFFFFFF, flags, data, dlc


def read_mcap(path, *, chunk_frames: int = DEFAULT_CHUNK_FRAMES) -> Iterator[FrameChunk]:
    """Stream the CAN frames of an MCAP file as FrameChunks."""
    from mcap.reader import NonSeekingReader  # deferred: the mcap packages load only for an MCAP file

    f = open_binary(path)
    b = ChunkBuilder()
    parts: list[FrameChunk] = []
    pending = 0
    stopped = None
    decoders: dict[int, object] = {}
    try:
        with quiet(*_LOGGERS):
            from mcap_ros2.decoder import DecoderFactory  # deferred: the mcap packages load only for an MCAP file

            factory = DecoderFactory()
            reader = NonSeekingReader(f, record_size_limit=1 << 30)
            it = reader.iter_messages(log_time_order=False)
        while True:
            item, stopped = _next_message(it, f)
            if item is None:
                break
            schema, channel, message = item
            if channel.message_encoding == RAW_ENCODING:
                try:
                    c = _raw_decode(message.data, b.channels)
                except (ValueError, struct.error, UnicodeDecodeError) as exc:
                    b.bad(message.log_time, f"raw-frame message: {exc}")
                    continue
                if len(b) or b.records:
                    parts.append(b.flush())
                parts.append(c)
                pending += len(c)
            elif _is_ros_frame(schema, channel):
                dec = decoders.get(schema.id)
                if dec is None:
                    with quiet(*_LOGGERS):
                        dec = decoders[schema.id] = factory.decoder_for("cdr", schema)
                try:
                    ts, can_id, flags, data, dlc = _ros_frame(dec, message)
                    b.add(ts, can_id, flags, data, b.channels.get(channel.topic), dlc)
                    pending += 1
                except Exception as exc:  # noqa: BLE001 - decoder errors vary
                    b.bad(message.log_time, f"can_msgs/Frame: {type(exc).__name__}")
            else:
                continue
            if pending >= chunk_frames:
                parts.append(b.flush())
                yield from _emit(parts, chunk_frames, None)
                parts, pending = [], 0
    finally:
        f.close()
    parts.append(b.flush())
    yield from _emit(parts, chunk_frames, stopped)


def _emit(parts: list[FrameChunk], step: int, stopped) -> Iterator[FrameChunk]:
    c = concat_chunks([p for p in parts if p.records or len(p)]) if parts else None
    if c is None:
        return
    n = len(c)
    pieces = []
    for a in range(0, max(n, 1), step):
        e = min(n, a + step)
        piece = c if n <= step else FrameChunk(
            timestamp_s=c.timestamp_s[a:e], can_id=c.can_id[a:e], flags=c.flags[a:e],
            dlc=c.dlc[a:e], data=c.data[a:e], channel=c.channel[a:e], channels=c.channels)
        piece.records = e - a
        pieces.append(piece)
    pieces[0].malformed = c.malformed
    pieces[0].records += c.malformed
    pieces[0].malformed_examples = c.malformed_examples if n > step else c.malformed_examples
    pieces[-1].stopped = stopped
    yield from pieces


def _ns(t: float) -> int:
    if not np.isfinite(t) or t < 0:
        return 0
    return int(round(t * 1e9))


def write_mcap(path, chunks: Iterable[FrameChunk], *, style: str = "raw",
               topic: str | None = None) -> int:
    """Write chunks to MCAP: ``style="raw"`` (the export above) or ``"ros2"``.

    ``ros2`` writes one ``can_msgs/msg/Frame`` CDR message per classic frame on
    ``topic`` (default ``/can/rx``), header.stamp = the frame time; CAN FD frames longer
    than 8 bytes cannot be expressed and are skipped.  Returns frames written.
    """
    if style == "raw":
        return _write_raw(path, chunks, topic or RAW_TOPIC)
    if style == "ros2":
        return _write_ros2(path, chunks, topic or "/can/rx")
    raise ValueError(f"unknown MCAP style {style!r} (raw or ros2)")


def _write_raw(path, chunks, topic: str) -> int:
    from mcap.writer import Writer  # deferred: the mcap packages load only for an MCAP file

    total = 0
    with atomic_output(path) as f:  # whole or not at all (gtrac_id.outputs)
        w = Writer(f, chunk_size=256 << 10)
        w.start(profile="", library="gtrac-id")
        sid = w.register_schema(name=RAW_SCHEMA, encoding="", data=b"")
        cid = w.register_channel(topic=topic, message_encoding=RAW_ENCODING, schema_id=sid)
        seq = 0
        for c in chunks:
            names = json.dumps(list(c.channels)).encode("utf-8")
            width = c.data.shape[1]
            for a in range(0, len(c), _RAW_BATCH):
                e = min(len(c), a + _RAW_BATCH)
                n = e - a
                payload = b"".join((
                    _RAW_HEAD.pack(b"GTRF", 1, width, n),
                    struct.pack("<H", len(names)), names,
                    c.timestamp_s[a:e].astype("<f8").tobytes(),
                    c.can_id[a:e].astype("<u4").tobytes(),
                    c.flags[a:e].astype("u1").tobytes(),
                    c.dlc[a:e].astype("u1").tobytes(),
                    c.channel[a:e].astype("<i2").tobytes(),
                    np.ascontiguousarray(c.data[a:e]).tobytes(),
                ))
                t = _ns(float(c.timestamp_s[a]))
                w.add_message(channel_id=cid, log_time=t, publish_time=t, data=payload,
                              sequence=seq)
                seq += 1
                total += n
        w.finish()
    return total


def _write_ros2(path, chunks, topic: str) -> int:
    from mcap_ros2.writer import Writer  # deferred: the mcap packages load only for an MCAP file

    total = 0
    with atomic_output(path) as f:  # whole or not at all (gtrac_id.outputs)
        w = Writer(f, chunk_size=256 << 10)
        schema = w.register_msgdef("can_msgs/msg/Frame", FRAME_MSGDEF)
        for c in chunks:
            ts = c.timestamp_s.tolist()
            ids = c.can_id.tolist()
            fl = c.flags.tolist()
            dl = c.dlc.tolist()
            for i in range(len(c)):
                if dl[i] > 8:
                    continue
                ns = _ns(ts[i])
                data = bytes(c.data[i, :8])
                if fl[i] & FLAG_REMOTE:
                    data = bytes(8)
                msg = {
                    "header": {"stamp": {"sec": ns // 1_000_000_000,
                                         "nanosec": ns % 1_000_000_000}, "frame_id": ""},
                    "id": ids[i], "is_rtr": bool(fl[i] & FLAG_REMOTE),
                    "is_extended": bool(fl[i] & FLAG_EXTENDED),
                    "is_error": bool(fl[i] & FLAG_ERROR), "dlc": dl[i],
                    "data": list(data),
                }
                w.write_message(topic, schema, msg, log_time=ns, publish_time=ns)
                total += 1
        w.finish()
    return total
