"""Canonical channels -> CAN frames: the inverse of :mod:`gtrac_id.bus.channels`.

:func:`encode_run` takes a run (a time-indexed table of the canonical channels of
docs/formats.md, seconds from the test start) and writes the whole G-trac bus
that carries it: every message of
:data:`~gtrac_id.can.encode.BUS_SCHEDULE` whose channels the run has, sampled at the
message's period (the run linearly interpolated there, compass angles modulo 360),
converted to the message's signals with the exact inverse of the conventions of
:mod:`gtrac_id.bus.channels` (:mod:`gtrac_id.bus.encode_signals`), and encoded through
:func:`~gtrac_id.can.encode.encode_samples` (quantisation, 'not available' for missing
values, counters and checksums); EC1 by TP BAM every 5 s, 129029 as NMEA 2000 fast
packets, Address Claimed of every node at the start.  The simulator writes its logs
with it.

:class:`MessageEncoder` encodes one message one sample at a time, to the same frames
that :func:`encode_run` writes for that sample: the twin (:mod:`gtrac_id.twin.node`)
sends with it.

Every message takes its timestamp from the decoder's rule: a multi-frame
message is stamped with its last frame, so its frames are placed to *complete* at the
sample time, and the values it carries are the run's at that time.  Sample times are on a
1 microsecond grid, so a text log (candump writes microseconds) keeps them exactly.
"""

from __future__ import annotations

from typing import Iterable, Mapping

import numpy as np

from gtrac_id.can import j1939
from gtrac_id.can.dbc import Database
from gtrac_id.can.encode import encode_message_row
from gtrac_id.can.encode import (
    BUS_SCHEDULE,
    NODE_ADDRESSES,
    MessageSchedule,
    encode_address_claims,
    encode_samples,
    merge_frames,
)
from gtrac_id.bus.channels import MESSAGE_CHANNEL_INPUTS
from gtrac_id.bus.encode_signals import (
    DEFAULT_ENGINE_CONFIG,
    STATUS_FIELDS,
    ChannelNoise,
    ChannelRun,
    Sampler,
    has_inputs,
    message_signals,
    sampled_signals,
)
from gtrac_id.can.transport.encode import bam_frames, fast_packet_frames
from gtrac_id.can.frames import FrameChunk
from gtrac_id.can.health import CHECKSUM_PGNS, COUNTER_PGNS, gtrac_checksum

__all__ = [
    "DEFAULT_START_S",
    "MESSAGE_OFFSETS_S",
    "MESSAGE_CHANNEL_INPUTS",
    "STATUS_FIELDS",
    "DEFAULT_ENGINE_CONFIG",
    "ChannelNoise",
    "ChannelRun",
    "MessageEncoder",
    "default_node_names",
    "sample_times",
    "message_signals",
    "run_signals",
    "transport_span",
    "encode_run",
]

#: Epoch time of the run's time 0 unless told (2026-06-09, a plausible recording date).
DEFAULT_START_S = 1_781_000_000.0

#: Time of each message's first sample after the run's first time, s.  Staggered by a
#: millisecond so that the nodes do not all send at the same instant, and after the
#: address claims (which take the first 6 ms).  EC1 completes 0.5 s in (its BAM takes
#: 0.3 s), the 129029 fast packet 22 ms in.  The automation computer sends its two
#: command messages together; the simulated tractor acts on them from its next 1 ms step
#: (:func:`gtrac_id.sim.logs.applied_commands`), 0.9 ms after them, so both commands
#: change at the same instant of a fit's grid (its command delay: 0.9 ms).
MESSAGE_OFFSETS_S: dict[int, float] = {
    61444: 0.0071,
    65251: 0.5,
    65096: 0.0081,
    65097: 0.0091,
    61449: 0.0101,
    44032: 0.0111,
    44288: 0.0121,
    129025: 0.0131,
    129026: 0.0141,
    127250: 0.0151,
    129029: 0.0221,
    65267: 0.0171,
    65296: 0.0181,
    65297: 0.0191,
    65298: 0.0191,
    65299: 0.0211,
}


def default_node_names() -> dict[int, int]:
    """64-bit NAMEs of the bus's nodes (industry group 2, self-configurable, maker code 1:
    reserved, nobody's real code), by source address; the same as the synthetic bus's."""
    return {
        sa: int(
            j1939.encode_names(
                identity_number=0x1000 + sa,
                manufacturer_code=1,
                ecu_instance=0,
                function_instance=0,
                function=function,
                vehicle_system=1,
                vehicle_system_instance=0,
                industry_group=2,
                arbitrary_address_capable=1,
            )
        )
        for sa, function in NODE_ADDRESSES.items()
    }


def sample_times(pgn: int, t0: float, t1: float, *, anchor_s: float | None = None,
                 period_s: float | None = None) -> np.ndarray:
    """Times (s, run time) of a message's samples over a run spanning ``[t0, t1]``.

    ``t0 + MESSAGE_OFFSETS_S[pgn] + k * period`` for k = 0, 1, ... while within ``t1``,
    rounded to the microsecond.  A multi-frame message completes at these times.

    With ``anchor_s`` (run time of one sample, e.g. the first of that message in a real
    log) the samples are phase-locked to it instead: ``anchor_s + k * period`` for every
    integer k (negative too) that falls within ``[t0, t1]``.  ``period_s`` replaces the
    schedule's period (:data:`~gtrac_id.can.encode.BUS_SCHEDULE`).
    """
    period = BUS_SCHEDULE[pgn].period_s if period_s is None else float(period_s)
    if not period > 0:
        raise ValueError(f"PGN {pgn}: period {period} must be > 0")
    if anchor_s is None:
        first = t0 + MESSAGE_OFFSETS_S[pgn]
    else:
        first = anchor_s + period * np.ceil((t0 - anchor_s) / period - 1e-9)
    if first > t1 + 1e-9:
        return np.empty(0)
    n = int(np.floor((t1 - first) / period + 1e-9)) + 1
    return np.round(first + period * np.arange(n), 6)


def _rng(entropy, pgn: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=(pgn, stream)))


def run_signals(
    run,
    *,
    start_s: float = DEFAULT_START_S,
    noise: ChannelNoise | None = None,
    seed: int | None = None,
    origin=None,
    messages: Iterable[int] | None = None,
    engine_config: Mapping[str, float] | None = None,
    phases: Mapping[int, tuple[float, float]] | None = None,
    _entropy=None,
) -> dict[int, tuple[np.ndarray, dict[str, np.ndarray]]]:
    """The signal values of every message that :func:`encode_run` sends, before encoding.

    The keyword arguments are those of :func:`encode_run`.

    Returns
    -------
    dict of int to (time_s, signals)
        Per PGN: the sample times (epoch s: ``start_s`` plus run time; for a multi-frame
        message the time its last frame completes it) and the physical signal values in
        the DBC's units and signs (noise included, not yet quantised).
    """
    r = run if isinstance(run, ChannelRun) else ChannelRun(run)
    entropy = _entropy if _entropy is not None else np.random.SeedSequence(seed).entropy
    if messages is None:
        pgns = [p for p in BUS_SCHEDULE if p in MESSAGE_CHANNEL_INPUTS and has_inputs(r, p, origin)]
    else:
        pgns = list(messages)
        unknown = [p for p in pgns if p not in MESSAGE_CHANNEL_INPUTS]
        if unknown:
            raise KeyError(f"no channel encoder for PGN(s) {unknown}")
    config = DEFAULT_ENGINE_CONFIG if engine_config is None else dict(engine_config)
    out = {}
    for pgn in pgns:
        anchor, period = (phases or {}).get(pgn, (None, None))
        t = sample_times(pgn, float(r.t[0]), float(r.t[-1]), period_s=period,
                         anchor_s=None if anchor is None else float(anchor) - start_s)
        t_abs = start_s + t
        sampler = Sampler(r, t, noise, _rng(entropy, pgn, 0))
        out[pgn] = (t_abs, sampled_signals(pgn, sampler, t_abs, origin, config))
    return out


def transport_span(database: Database, pgn: int) -> float:
    """Time from a multi-frame message's first frame to its last, s (0 for a single frame)."""
    if BUS_SCHEDULE[pgn].transport == "single":
        return 0.0
    probe = encode_samples(database, pgn, np.zeros(1), {})
    return float(probe.timestamp_s.max() - probe.timestamp_s.min())




class MessageEncoder:
    """One message of the bus, encoded one sample at a time.

    ``encode(run, time_s, index=i)`` gives the frames that :func:`encode_run` writes for
    the ``i``-th sample of that message when it falls at ``time_s``: bit for bit the
    same without noise (with noise, the same noise model, drawn from the caller's
    ``rng``).  The Counter of the proprietary messages is ``i % 16``, the fast-packet
    sequence number ``i % 8``; a multi-frame message completes at ``time_s``.  A live
    sender (the twin) builds each message with it just before the message is due.

    Parameters
    ----------
    database : Database
        The project DBC (:func:`gtrac_id.can.dbc.load_database`).
    pgn : int
        A message of :data:`~gtrac_id.can.encode.BUS_SCHEDULE` with a channel encoder
        (:data:`MESSAGE_CHANNEL_INPUTS`).
    origin : LocalFrame, optional
        Reference point of ``x_m``/``y_m`` (position messages of runs without lat/lon).
    noise : ChannelNoise, optional
        Measurement noise added before quantisation.
    engine_config : mapping of str to float, optional
        EC1's fields besides the reference torque (default :data:`DEFAULT_ENGINE_CONFIG`).
    schedule : MessageSchedule, optional
        Default: the message's entry in :data:`~gtrac_id.can.encode.BUS_SCHEDULE`.

    Attributes
    ----------
    span_s : float
        Time from the message's first frame to its last, s (:func:`transport_span`).
    """

    def __init__(self, database: Database, pgn: int, *, origin=None, noise: ChannelNoise | None = None,
                 engine_config: Mapping[str, float] | None = None, schedule: MessageSchedule | None = None) -> None:
        if pgn not in MESSAGE_CHANNEL_INPUTS or pgn not in BUS_SCHEDULE:
            raise KeyError(f"no channel encoder for PGN {pgn}")
        self.pgn = int(pgn)
        self.layout = database[pgn]
        self.schedule = schedule or BUS_SCHEDULE[pgn]
        self.origin = origin
        self.noise = noise
        self.engine_config = DEFAULT_ENGINE_CONFIG if engine_config is None else dict(engine_config)
        self.span_s = transport_span(database, pgn)
        self._ids: dict[int, int] = {}

    def signals(self, run: ChannelRun, time_s: float, *, start_s: float = DEFAULT_START_S,
                rng: np.random.Generator | None = None) -> dict[str, np.ndarray]:
        """The message's physical signals at ``time_s`` (s of run time), each of shape (1,)
        (:func:`~gtrac_id.bus.encode_signals.message_signals`); ``start_s`` is the epoch
        of run time 0, ``rng`` draws the noise."""
        return message_signals(self.pgn, run, np.array([float(time_s)]), start_s=start_s, origin=self.origin,
                               noise=self.noise, rng=rng, engine_config=self.engine_config)

    def frames(self, signals: Mapping[str, object], time_s: float, *, index: int,
               source_address: int | None = None) -> list[tuple[float, int, bytes]]:
        """The frames of one sample from its signals (:meth:`signals`).

        Parameters
        ----------
        signals : mapping of str to float or array of one element
            Physical values; those not given are sent as 'not available'.
        time_s : float
            The sample's time, s: the last frame's; the first is ``span_s`` earlier.
        index : int
            The sample's number in the sender's sequence (Counter, fast-packet sequence).
        source_address : int, optional
            Default: the schedule's.

        Returns
        -------
        list of (time_s, can_id, data)
            In time order: the time of each frame (same clock as ``time_s``), its 29-bit
            identifier and its payload (8 bytes for the frames of a multi-frame message).
        """
        sched = self.schedule
        sa = sched.source_address if source_address is None else int(source_address)
        values = dict(signals)
        if self.pgn in COUNTER_PGNS and "Counter" not in values:
            values["Counter"] = float(index % 16)
        payload = encode_message_row(self.layout, values)
        if self.pgn in CHECKSUM_PGNS:
            b = bytearray(payload)
            b[7] = (b[7] & 0x0F) | (int(gtrac_checksum(np.frombuffer(payload, np.uint8).reshape(1, -1))[0]) << 4)
            payload = bytes(b)
        t0 = float(time_s) - self.span_s
        if sched.transport == "single":
            can_id = self._ids.get(sa)
            if can_id is None:
                can_id = self._ids[sa] = int(j1939.make_id(self.pgn, sa, sched.priority))
            return [(t0, can_id, payload)]
        if sched.transport == "bam":
            ids, data, ts = bam_frames(self.pgn, payload, sa, sched.priority, t0)
        else:
            ids, data, ts = fast_packet_frames(self.pgn, payload, sa, sched.priority, index % 8, t0)
        return [(float(t), int(i), bytes(d[:8])) for t, i, d in zip(ts, ids, data)]

    def encode(self, run: ChannelRun, time_s: float, *, index: int, start_s: float = DEFAULT_START_S,
               rng: np.random.Generator | None = None,
               source_address: int | None = None) -> list[tuple[float, int, bytes]]:
        """The frames of the sample at ``time_s``: :meth:`signals` then :meth:`frames`."""
        return self.frames(self.signals(run, time_s, start_s=start_s, rng=rng), time_s, index=index,
                           source_address=source_address)


def encode_run(
    database: Database,
    run,
    *,
    start_s: float = DEFAULT_START_S,
    noise: ChannelNoise | None = None,
    seed: int | None = None,
    drop_fraction: float = 0.0,
    origin=None,
    messages: Iterable[int] | None = None,
    names: Mapping[int, int] | None = None,
    engine_config: Mapping[str, float] | None = None,
    phases: Mapping[int, tuple[float, float]] | None = None,
) -> FrameChunk:
    """Encode a run of canonical channels into the frames of the G-trac bus.

    Parameters
    ----------
    database : Database
        The project DBC (:func:`gtrac_id.can.dbc.load_database`).
    run : pandas.DataFrame or dict of str to ndarray
        ``time_s`` (a column, a key, or the DataFrame's index: seconds from the test
        start, strictly increasing, typically a uniform 1 ms grid) and canonical channels
        (scalars are broadcast), NaN where unknown.  Positions as ``lat_deg``/``lon_deg``
        (the antenna's: the lever arm is the simulator's business), or ``x_m``/``y_m``
        (east, north; optional ``z_m`` up) about ``origin`` (lat/lon win when a run has
        both).  Optional status columns, held from one value to the next: see
        :data:`STATUS_FIELDS`.  Other columns are ignored.
    start_s : float
        Epoch time of run time 0: the log's timestamps are ``start_s + time``.
    noise : ChannelNoise, optional
        Measurement noise added before quantisation; None for none.
    seed : int, optional
        Seed of the noise and of the drops; the same seed gives the same frames, and
        the noise does not depend on ``drop_fraction``.
    drop_fraction : float
        Fraction of the message samples lost on the bus, at random: a lost single-frame
        message is one frame; a lost BAM or fast packet loses its whole session (never
        part of one), so the dropped fraction of frames is about ``drop_fraction``.
        Counters and fast-packet sequence numbers are assigned before the loss, so a
        decoder sees the jumps.  Address claims are never dropped.
    origin : LocalFrame, optional
        Reference point of ``x_m``/``y_m`` (needed when the run has no lat/lon).
    messages : iterable of int, optional
        PGNs to send; default every message of which the run has a channel.
    names : dict of int to int, optional
        NAMEs to claim, by source address; default :func:`default_node_names`; ``{}``
        for no claims.
    engine_config : dict of str to float, optional
        EC1 signals other than the reference torque; default
        :data:`DEFAULT_ENGINE_CONFIG`.
    phases : dict of int to (float, float), optional
        Per PGN, ``(epoch time of one of its samples, period s)``: that message is sent
        at those times plus whole periods, within the run (:func:`sample_times` with an
        anchor), e.g. locked to the frames of a real log; a multi-frame message
        completes at them.  Messages not in it keep :data:`MESSAGE_OFFSETS_S` and their
        schedule's period.

    Returns
    -------
    FrameChunk
        Every frame in time order; ``records`` equals the number of frames.
    """
    if not 0.0 <= drop_fraction < 1.0:
        raise ValueError("drop_fraction must be in [0, 1)")
    entropy = np.random.SeedSequence(seed).entropy
    r = run if isinstance(run, ChannelRun) else ChannelRun(run)
    sig = run_signals(
        r, start_s=start_s, noise=noise, origin=origin, messages=messages, engine_config=engine_config,
        phases=phases, _entropy=entropy,
    )
    parts = []
    claims = default_node_names() if names is None else dict(names)
    if claims:  # at the run's start, 1 ms apart, before the first message
        parts.append(encode_address_claims(database, start_s + float(r.t[0]), claims))
    for pgn, (t, values) in sig.items():
        span = transport_span(database, pgn)
        n = t.size
        # Counters (encode_samples counts 0, 1, ...) and fast-packet sequence numbers are
        # the sender's, so they are assigned to every sample before any loss.
        chunk = encode_samples(database, pgn, t - span, values)
        if drop_fraction > 0 and n:
            keep = _rng(entropy, pgn, 1).random(n) >= drop_fraction
            per = len(chunk) // n  # frames per sample: sessions never overlap (period >> span)
            chunk = chunk.select(np.repeat(keep, per))
        chunk.records = len(chunk)
        parts.append(chunk)
    out = merge_frames(parts)
    out.records = len(out)
    return out
