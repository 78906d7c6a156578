"""The recorder: every frame of a live bus to a log the decoder reads.

By the suffix: ``.log`` candump (python-can's ``CanutilsLogWriter``), ``.asc`` Vector
ASCII (``ASCWriter``), ``.blf`` Vector binary (``BLFWriter``), ``.mcap`` the project's
raw-frame MCAP export (:func:`gtrac_id.can.io.mcaplog.write_mcap`: python-can has no
MCAP writer), fed chunk by chunk while recording.  Timestamps are the bus's
(``can.Message.timestamp``: epoch seconds on ``socketcan`` and ``virtual``); an ASC
log, as python-can writes it, counts from its first frame.
"""

from __future__ import annotations

import io
import locale
from pathlib import Path
from typing import Iterator

import can
import numpy as np
from can.util import channel2int

from gtrac_id.can.frames import FLAG_ERROR, FLAG_EXTENDED, FLAG_FD, FLAG_REMOTE, FrameChunk
from gtrac_id.can.io.mcaplog import write_mcap
from gtrac_id.errors import BusError, UsageError
from gtrac_id.outputs import AtomicOutput
from gtrac_id.twin.bus import BusWorker

__all__ = ["RECORD_SUFFIXES", "Recorder", "messages_to_chunk"]

#: Suffix -> format written.
RECORD_SUFFIXES: dict[str, str] = {".log": "candump", ".asc": "asc", ".blf": "blf", ".mcap": "mcap"}
_WRITERS = {".log": "CanutilsLogWriter", ".asc": "ASCWriter", ".blf": "BLFWriter"}
_CHUNK_FRAMES = 4096


def messages_to_chunk(messages: list[can.Message]) -> FrameChunk:
    """python-can messages as a :class:`~gtrac_id.can.frames.FrameChunk` (classic or FD)."""
    n = len(messages)
    width = 64 if any(len(m.data) > 8 for m in messages) else 8
    data = np.zeros((n, width), np.uint8)
    flags = np.zeros(n, np.uint8)
    for i, m in enumerate(messages):
        d = bytes(m.data)
        data[i, :len(d)] = np.frombuffer(d, np.uint8)
        flags[i] = ((FLAG_EXTENDED if m.is_extended_id else 0) | (FLAG_REMOTE if m.is_remote_frame else 0)
                    | (FLAG_ERROR if m.is_error_frame else 0) | (FLAG_FD if m.is_fd else 0))
    return FrameChunk(
        timestamp_s=np.array([m.timestamp for m in messages], np.float64),
        can_id=np.array([m.arbitration_id for m in messages], np.uint32),
        flags=flags,
        dlc=np.array([len(m.data) if not m.is_remote_frame else m.dlc for m in messages], np.uint8),
        data=data,
        channel=np.full(n, -1, np.int16),
        records=n,
    )


def _small_channel(channel) -> bool:
    n = channel2int(channel)
    return n is not None and 0 <= n < 255


class Recorder(BusWorker):
    """Write every frame ``bus`` receives to ``path`` until :meth:`stop`.

    Parameters
    ----------
    bus : can.BusABC
        The bus to listen on (the caller keeps it).
    path : str or Path
        ``.log``, ``.asc``, ``.blf`` or ``.mcap``; the folder is made if needed.
    duration_s : float, optional
        End by itself after this long, s.
    """

    thread_name = "gtrac-id recorder"

    def __init__(self, bus: can.BusABC, path: str | Path, *, duration_s: float | None = None) -> None:
        super().__init__(bus)
        self.path = Path(path)
        self.suffix = self.path.suffix.lower()
        if self.suffix not in RECORD_SUFFIXES:
            raise UsageError(f"cannot record to {self.suffix or 'a file without a suffix'} "
                             f"(use {', '.join(RECORD_SUFFIXES)})", self.path)
        self.duration_s = duration_s
        self.frames = 0
        self._writer = None
        self._target = None
        self._failure: BusError | None = None

    def _open(self) -> None:
        if self.suffix != ".mcap":
            # the recording goes into a temporary file beside the target, renamed onto it
            # when the recording ends (gtrac_id.outputs): never a part under its name
            self._target = AtomicOutput(self.path)
            raw = self._target.open("wb")
            cls = getattr(can, _WRITERS[self.suffix])
            if self.suffix == ".blf":
                self._writer = cls(raw)
            else:  # as python-can opens a path: text, the locale's encoding
                self._writer = cls(io.TextIOWrapper(raw, encoding=locale.getpreferredencoding(False)))

    def _messages(self) -> Iterator[can.Message]:
        # a bus error ends the stream (so that the file is closed whole) and is raised after
        while not self._stopping.is_set():
            if self.duration_s is not None and self.now() >= self.duration_s:
                break
            try:
                msg = self._sleep_recv(self.now() + 0.05)
            except BusError as exc:
                self._failure = exc
                return
            if msg is not None:
                self.frames += 1
                yield msg

    def _chunks(self) -> Iterator[FrameChunk]:
        batch: list[can.Message] = []
        last = self.now()
        for msg in self._messages():
            batch.append(msg)
            if len(batch) >= _CHUNK_FRAMES or self.now() - last > 1.0:
                yield messages_to_chunk(batch)
                batch, last = [], self.now()
        if batch:
            yield messages_to_chunk(batch)

    def _run(self) -> None:
        try:
            self._open()
            if self.suffix == ".mcap":
                write_mcap(self.path, self._chunks())
            else:
                numbered = self.suffix in (".asc", ".blf")
                for msg in self._messages():
                    if numbered and not _small_channel(msg.channel):
                        # ASC and BLF number their channels (BLF in 16 bits): a bus name whose
                        # trailing digits are no small number (a virtual bus 'test-5871203')
                        # is written as the writers' default channel 1
                        msg.channel = None
                    self._writer.on_message_received(msg)
        except OSError as exc:  # the file's (the bus's errors come as BusError): name it
            if exc.filename is None:
                exc.filename = str(self.path)
            raise
        if self._failure is not None:
            raise self._failure

    def _finish(self) -> None:
        target, self._target = self._target, None
        if self._writer is not None:
            writer, self._writer = self._writer, None
            try:
                writer.stop()
            except BaseException as exc:
                if target is None:
                    raise
                target.abort()
                raise target.named(exc)
        if target is not None:
            target.commit()  # the frames received until the stop: a complete log

