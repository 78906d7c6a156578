"""Decoded channels as MCAP for Foxglove: ``gtrac-id decode LOG -o OUT.mcap``.

One topic per message group, each a JSON-schema channel (message encoding ``json``,
schema encoding ``jsonschema``), one message per decoded sample::

    /gtrac/steering            65296 GTRAC_AxleSteerStatus    front/rear_axle_angle_deg
    /gtrac/steering_command    65297 GTRAC_SteerCommand       front/rear_axle_angle_cmd_deg
    /gtrac/speed_command       65298 GTRAC_SpeedCommand       speed_cmd_mps
    /gtrac/drive               65299 GTRAC_DriveStatus        drive_speed_ratio, wheel speeds
    /gtrac/engine              61444 EEC1                     engine_speed_rpm, engine_torque_pct
    /gtrac/engine_configuration 65251 EC1                     engine_reference_torque_nm
    /gtrac/wheel_speed         65096                          wheel_speed_mps
    /gtrac/ground_speed        65097                          ground_speed_mps
    /gtrac/vehicle_dynamics    61449 VDC2                     yaw_rate_dps, ay_mps2, ax_mps2
    /gtrac/guidance/status     44032                          curvature_per_m
    /gtrac/guidance/command    44288                          curvature_cmd_per_m
    /gtrac/gnss/position       129029, 129025, 65267          lat_deg, lon_deg, x_m, y_m
    /gtrac/gnss/course         129026                         course_deg, sog_mps
    /gtrac/gnss/heading        127250                         heading_deg

Each message holds ``timestamp`` ({sec, nsec}, the sample's log time), ``time_s`` (the
decoder's float seconds), ``pgn``, ``source_address`` and the group's channels (null
where the sample has none), exactly the values of ``gtrac-id decode``'s native-rate rows.

``/gtrac/gnss/fix`` is the GNSS track as ``foxglove.LocationFix`` (Foxglove's Map
panel): one message per GNSS epoch from its best message (129029, else 129025, else
65267: :func:`gtrac_id.geo.preferred_fixes`), altitude from the latest 129029
(the first one of its chunk before any; 0 in a log without 129029), frame ``gnss``, the
covariance unknown (type 0: the bus carries no accuracy).

``/can/raw`` keeps every classic frame beside, as ROS 2 ``can_msgs/msg/Frame`` (CDR),
so the file is itself a log again (``gtrac-id decode OUT.mcap`` reads the frames back).
CAN FD frames longer than 8 bytes cannot be expressed there and are left out (counted).

Log and publish times are the sample's time in nanoseconds: epoch nanoseconds for logs
with an epoch clock, nanoseconds from the start of the recording for ASC and TRC.  The
file is written as the log is decoded, chunk by chunk (MCAP chunks of 1 MiB, zstd), in
bounded memory: each decoded sample follows the frame that completed it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from gtrac_id import __version__
from gtrac_id.bus.channels import MESSAGE_CHANNELS
from gtrac_id.decoding.rows import COLUMN_UNITS, EPOCH_NS_LIMIT_S
from gtrac_id.geo import POSITION_PGNS as _POSITION_PGNS
from gtrac_id.can.frames import FLAG_ERROR, FLAG_EXTENDED, FLAG_REMOTE
from gtrac_id.can.io.mcaplog import FRAME_MSGDEF
from gtrac_id.decoding.pipeline import ChannelStream
from gtrac_id.geo import preferred_fixes
from gtrac_id.outputs import AtomicOutput

__all__ = ["GROUP_TOPICS", "LOCATION_TOPIC", "RAW_TOPIC", "LOCATION_FIX_SCHEMA", "group_schema", "cdr_frames",
           "decode_to_mcap"]

#: PGN -> topic of its message group.
GROUP_TOPICS: dict[int, str] = {
    65296: "/gtrac/steering",
    65297: "/gtrac/steering_command",
    65298: "/gtrac/speed_command",
    65299: "/gtrac/drive",
    61444: "/gtrac/engine",
    65251: "/gtrac/engine_configuration",
    65096: "/gtrac/wheel_speed",
    65097: "/gtrac/ground_speed",
    61449: "/gtrac/vehicle_dynamics",
    44032: "/gtrac/guidance/status",
    44288: "/gtrac/guidance/command",
    129029: "/gtrac/gnss/position",
    129025: "/gtrac/gnss/position",
    65267: "/gtrac/gnss/position",
    129026: "/gtrac/gnss/course",
    127250: "/gtrac/gnss/heading",
}
LOCATION_TOPIC = "/gtrac/gnss/fix"
RAW_TOPIC = "/can/raw"
_ALTITUDE_PGN = 129029
_EPOCH_GAP_S = 0.05  # preferred_fixes' epoch: fixes this close may be one epoch

_COMMON_FIELDS = ("timestamp", "time_s", "pgn", "source_address")
_TIME = {"type": "object", "title": "time", "properties": {
    "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}

#: foxglove.LocationFix as Foxglove publishes its JSON schema (the fields of its spec).
LOCATION_FIX_SCHEMA: dict = {
    "title": "foxglove.LocationFix",
    "description": "A navigation satellite fix for any Global Navigation Satellite System",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of the message"},
        "frame_id": {"type": "string", "description": "Frame for the sensor"},
        "latitude": {"type": "number", "description": "Latitude in degrees"},
        "longitude": {"type": "number", "description": "Longitude in degrees"},
        "altitude": {"type": "number", "description": "Altitude in meters"},
        "position_covariance": {"type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9,
                                "description": "Position covariance (m^2), ENU, row-major"},
        "position_covariance_type": {"title": "foxglove.PositionCovarianceType", "oneOf": [
            {"title": "UNKNOWN", "const": 0}, {"title": "APPROXIMATED", "const": 1},
            {"title": "DIAGONAL_KNOWN", "const": 2}, {"title": "KNOWN", "const": 3}]},
    },
}

# ROS 2 can_msgs/msg/Frame in CDR, little-endian: a 4-byte encapsulation header, then
# (offsets from its end) stamp.sec i32 @0, stamp.nanosec u32 @4, frame_id (u32 length 1,
# one NUL) @8, pad to @16, id u32 @16, is_rtr, is_extended, is_error, dlc @20..23,
# data u8[8] @24.  A fixed 36 bytes: laid out for all frames of a chunk at once (the
# per-message encoder of mcap_ros2 costs 22 us a frame, an hour of bus 30 s); the tests
# hold every message to mcap_ros2's decoder.
_CDR = np.dtype({"names": ["enc", "sec", "nsec", "strlen", "id", "rtr", "ext", "err", "dlc", "data"],
                 "formats": ["<u4", "<i4", "<u4", "<u4", "<u4", "u1", "u1", "u1", "u1", ("u1", 8)],
                 "offsets": [0, 4, 8, 12, 20, 24, 25, 26, 27, 28], "itemsize": 36})
_CDR_LE = 0x00000100  # bytes 00 01 00 00


def group_schema(topic: str, pgns: list[int]) -> dict:
    """The JSON schema of a message group's messages (its channels, units in descriptions)."""
    channels: list[str] = []
    for p in pgns:
        for spec in MESSAGE_CHANNELS.get(p, ()):
            if spec.channel not in channels:
                channels.append(spec.channel)
        if p in _POSITION_PGNS:
            channels += [c for c in ("x_m", "y_m") if c not in channels]
    props: dict[str, Any] = {
        "timestamp": {**_TIME, "description": "log time of the sample"},
        "time_s": {"type": "number", "description": "log time, s (as gtrac-id decode's time_s)"},
        "pgn": {"type": "integer"},
        "source_address": {"type": "integer", "minimum": 0, "maximum": 255},
    }
    for c in channels:
        props[c] = {"type": ["number", "null"], "description": COLUMN_UNITS.get(c, "")}
    return {"title": f"gtrac_id{topic.replace('/gtrac', '').replace('/', '.')}", "type": "object",
            "properties": props, "required": list(props)}


def _log_ns(t: np.ndarray) -> np.ndarray:
    """Log times as non-negative integer ns (exact split of the float; see rows.epoch_ns);
    0 where the time is negative, not finite or after 2262 (beyond int64 ns; the message's
    ``time_s`` keeps the log's time)."""
    t = np.where((t > 0) & (t < EPOCH_NS_LIMIT_S), t, 0.0)
    whole = np.floor(t)
    return whole.astype(np.int64) * 1_000_000_000 + np.rint((t - whole) * 1e9).astype(np.int64)


def cdr_frames(chunk: Any) -> tuple[np.ndarray, np.ndarray]:
    """The classic frames of a chunk as ``can_msgs/msg/Frame`` CDR payloads.

    Returns
    -------
    payloads : ndarray of uint8, shape (k, 36)
        One message per classic frame (k <= n).
    index : ndarray of int64, shape (k,)
        Which frames of the chunk they are (CAN FD frames longer than 8 bytes are not).
    """
    index = np.flatnonzero(chunk.dlc <= 8)
    ns = _log_ns(chunk.timestamp_s[index])
    rec = np.zeros(index.size, _CDR)
    rec["enc"] = _CDR_LE
    rec["sec"] = ns // 1_000_000_000
    rec["nsec"] = ns % 1_000_000_000
    rec["strlen"] = 1
    flags = chunk.flags[index]
    rec["id"] = chunk.can_id[index]
    rec["rtr"] = (flags & FLAG_REMOTE) != 0
    rec["ext"] = (flags & FLAG_EXTENDED) != 0
    rec["err"] = (flags & FLAG_ERROR) != 0
    rec["dlc"] = chunk.dlc[index]
    data = np.ascontiguousarray(chunk.data[index, :8])
    data[rec["rtr"].astype(bool)] = 0
    rec["data"] = data
    return rec.view(np.uint8).reshape(index.size, 36), index


class _McapOut:
    """The MCAP writer with lazily registered topics."""

    def __init__(self, f) -> None:
        from mcap.writer import CompressionType, Writer  # deferred: the mcap package only for --format mcap

        self.w = Writer(f, chunk_size=1 << 20, compression=CompressionType.ZSTD)
        self.w.start(profile="", library=f"gtrac-id {__version__}")
        self.channels: dict[str, int] = {}
        self.sequence: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        raw = self.w.register_schema(name="can_msgs/msg/Frame", encoding="ros2msg", data=FRAME_MSGDEF.encode())
        self._add_channel(RAW_TOPIC, raw, "cdr")

    def _add_channel(self, topic: str, schema_id: int, encoding: str) -> None:
        self.channels[topic] = self.w.register_channel(topic=topic, message_encoding=encoding, schema_id=schema_id)
        self.sequence[topic] = 0
        self.counts[topic] = 0

    def json_topic(self, topic: str, schema: dict) -> None:
        if topic not in self.channels:
            sid = self.w.register_schema(name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode())
            self._add_channel(topic, sid, "json")

    def add(self, topic: str, ns: int, data: bytes) -> None:
        seq = self.sequence[topic]
        self.w.add_message(self.channels[topic], log_time=ns, data=data, publish_time=ns, sequence=seq)
        self.sequence[topic] = seq + 1
        self.counts[topic] += 1

    def finish(self) -> None:
        self.w.finish()


def _num(v: float) -> float | None:
    return v if v == v else None  # NaN -> null


def _group_messages(part: tuple, channels: list[str]) -> tuple[np.ndarray, np.ndarray, list[bytes]]:
    """One message group's JSON messages of a chunk: (frame index, ns, payloads); every
    channel of the group's schema, null where the message (its DBC) does not carry it."""
    t, pgn, sa, fi, chans = part
    ns = _log_ns(t)
    names = list(channels)
    cols = [chans[n].tolist() if n in chans else [float("nan")] * len(t) for n in names]
    sec, nsec = (ns // 1_000_000_000).tolist(), (ns % 1_000_000_000).tolist()
    out = []
    for i, (ti, si) in enumerate(zip(t.tolist(), sa.tolist())):
        msg = {"timestamp": {"sec": sec[i], "nsec": nsec[i]}, "time_s": ti, "pgn": int(pgn), "source_address": si}
        for n, col in zip(names, cols):
            msg[n] = _num(col[i])
        out.append(json.dumps(msg, separators=(",", ":"), allow_nan=False).encode())
    return fi, ns, out


class _Track:
    """foxglove.LocationFix messages of the best fix per GNSS epoch, across chunks.

    Fixes within one epoch gap of a chunk's last fix wait for the next chunk, where a
    better message of the same epoch may still come; the rest are settled.
    """

    def __init__(self) -> None:
        self.held = {k: np.empty(0) for k in ("t", "pgn", "lat", "lon")}
        self.altitude: float | None = None

    def feed(self, parts: list[tuple], heights: tuple[np.ndarray, np.ndarray], final: bool = False) -> list:
        cols = {k: [v] for k, v in self.held.items()}
        for t, pgn, _sa, _fi, chans in parts:
            if pgn in _POSITION_PGNS and "lat_deg" in chans:
                ok = np.isfinite(chans["lat_deg"]) & np.isfinite(chans["lon_deg"])
                cols["t"].append(t[ok])
                cols["pgn"].append(np.full(int(ok.sum()), float(pgn)))
                cols["lat"].append(chans["lat_deg"][ok])
                cols["lon"].append(chans["lon_deg"][ok])
        c = {k: np.concatenate(v) for k, v in cols.items()}
        if c["t"].size == 0:
            return []
        settle = np.ones(c["t"].size, bool) if final else c["t"] < c["t"].max() - _EPOCH_GAP_S
        keep = preferred_fixes(c["t"], c["pgn"].astype(np.int64))
        self.held = {k: v[~settle] for k, v in c.items()}
        sel = np.flatnonzero(settle & keep)
        sel = sel[np.argsort(c["t"][sel], kind="stable")]
        ht, hv = heights
        out = []
        for i in sel:
            t = c["t"][i]
            k = int(np.searchsorted(ht, t, side="right"))
            if k > 0:  # the latest altitude at or before the fix
                alt = float(hv[k - 1])
            elif self.altitude is not None:  # ... from an earlier chunk
                alt = self.altitude
            else:  # none yet: the first of this chunk, else 0
                alt = float(hv[0]) if hv.size else 0.0
            out.append((t, float(c["lat"][i]), float(c["lon"][i]), alt))
        if hv.size:
            self.altitude = float(hv[-1])
        return out


def _location_messages(fixes: list) -> list[tuple[int, bytes]]:
    out = []
    for t, lat, lon, alt in fixes:
        ns = int(_log_ns(np.array([t]))[0])
        msg = {"timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}, "frame_id": "gnss",
               "latitude": lat, "longitude": lon, "altitude": alt, "position_covariance": [0.0] * 9,
               "position_covariance_type": 0}
        out.append((ns, json.dumps(msg, separators=(",", ":")).encode()))
    return out


def _heights(messages: list, sources: dict[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """129029's altitudes of a chunk in time order: (time_s, altitude_m), finite only."""
    for ms in messages:
        if ms.pgn == _ALTITUDE_PGN and "Altitude" in ms.signals:
            t, alt = ms.time_s, np.asarray(ms.signals["Altitude"], np.float64)
            want = sources.get(_ALTITUDE_PGN)
            ok = np.isfinite(alt) & (ms.source_address == want if want is not None else True)
            order = np.argsort(t[ok], kind="stable")
            return t[ok][order], alt[ok][order]
    return np.empty(0), np.empty(0)


def decode_to_mcap(path: str | Path, out: str | Path, *, options: Any = None, database: Any = None) -> dict:
    """Decode a log and write its channels, GNSS track and raw frames as MCAP, streaming.

    Parameters
    ----------
    path : str or Path
        The log.
    out : str or Path
        The ``.mcap`` file (written under a temporary name, then renamed: whole or not at
        all, see :mod:`gtrac_id.outputs`); never the log itself.
    options : DecodeOptions, optional
    database : Database, optional

    Returns
    -------
    dict
        The decode summary (as :func:`gtrac_id.decoding.pipeline.decode_to_file`), with ``mcap``:
        messages per topic and ``fd_frames_left_out``.
    """
    out = Path(out)
    stream = ChannelStream(path, options, database)
    track = _Track()
    left_out = 0
    with AtomicOutput(out, inputs=(path,)) as target:  # renamed onto ``out`` once complete
        with target.open("wb") as f:
            w = _McapOut(f)
            for chunk, messages, parts in stream.iter_chunks():
                payloads, index = cdr_frames(chunk)
                left_out += len(chunk) - index.size
                raw_ns = _log_ns(chunk.timestamp_s[index])
                groups = []
                for part in parts.parts if parts is not None else []:
                    topic = GROUP_TOPICS.get(part[1], f"/gtrac/pgn_{part[1]}")
                    schema = group_schema(topic, [p for p, t in GROUP_TOPICS.items() if t == topic] or [part[1]])
                    w.json_topic(topic, schema)
                    fields = [c for c in schema["properties"] if c not in _COMMON_FIELDS]
                    fi, ns, data = _group_messages(part, fields or list(part[4]))
                    groups.append((topic, fi, ns, data))
                _write_in_bus_order(w, payloads, index, raw_ns, groups)
                fixes = track.feed(parts.parts if parts is not None else [], _heights(messages, stream.options.sources))
                if fixes:
                    w.json_topic(LOCATION_TOPIC, LOCATION_FIX_SCHEMA)
                    for ns, data in _location_messages(fixes):
                        w.add(LOCATION_TOPIC, ns, data)
            fixes = track.feed([], (np.empty(0), np.empty(0)), final=True)
            if fixes:
                w.json_topic(LOCATION_TOPIC, LOCATION_FIX_SCHEMA)
                for ns, data in _location_messages(fixes):
                    w.add(LOCATION_TOPIC, ns, data)
            w.finish()
    summary = stream.summary
    summary["mcap"] = {"messages": dict(w.counts), "fd_frames_left_out": int(left_out)}
    return summary


def _write_in_bus_order(w: _McapOut, payloads: np.ndarray, index: np.ndarray, raw_ns: np.ndarray,
                        groups: list) -> None:
    """Raw frames and decoded samples of a chunk, each sample after the frame that completed it."""
    topics, fis, nss, datas = [], [], [], []
    for topic, fi, ns, data in groups:
        topics += [topic] * len(data)
        fis.append(fi)
        nss.append(ns)
        datas += data
    fi_all = np.concatenate(fis) if fis else np.empty(0, np.int64)
    ns_all = (np.concatenate(nss) if nss else np.empty(0, np.int64)).tolist()
    order = np.argsort(fi_all, kind="stable").tolist()
    fi_sorted = fi_all[order].tolist() if order else []
    raw = payloads.tobytes()
    j = 0
    for k, (frame, ns) in enumerate(zip(index.tolist(), raw_ns.tolist())):
        while j < len(order) and fi_sorted[j] < frame:
            i = order[j]
            w.add(topics[i], ns_all[i], datas[i])
            j += 1
        w.add(RAW_TOPIC, ns, raw[36 * k: 36 * k + 36])
        while j < len(order) and fi_sorted[j] == frame:
            i = order[j]
            w.add(topics[i], ns_all[i], datas[i])
            j += 1
    for jj in range(j, len(order)):
        i = order[jj]
        w.add(topics[i], ns_all[i], datas[i])
