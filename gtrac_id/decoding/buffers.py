"""The matrix buffers decoded chunks are assembled in.

:class:`MatrixPool` hands out the NaN-filled (channels x rows) matrices of the chunks'
rows (:class:`~gtrac_id.decoding.rows.RowParts`), reusing a few buffers so the memory
stays flat; the table writer gives them back once a chunk is written.
"""

from __future__ import annotations

import queue

import numpy as np

from gtrac_id.bus.channels import CANONICAL_CHANNELS

__all__ = ["MatrixPool", "Slot"]


class Slot:
    """One reusable matrix buffer of a :class:`MatrixPool`: ``flat`` holds a (channels x
    ``stride``) matrix whose rows [0, ``filled``) are NaN except at the ``dirty`` entries
    the last chunk wrote (channel indices, row indices)."""

    __slots__ = ("flat", "stride", "dirty", "filled")

    def __init__(self, stride: int) -> None:
        self.stride = stride
        self.flat = np.empty(len(CANONICAL_CHANNELS) * stride)
        self.filled = 0
        self.dirty: list[tuple[list[int], np.ndarray]] = []

    def matrix(self, n: int, fill: bool = True) -> np.ndarray:
        m = self.flat.reshape(len(CANONICAL_CHANNELS), self.stride)
        if not fill:  # the caller writes every cell of the n rows (kernels.assemble_rows)
            self.filled = 0
            self.dirty.clear()
        elif n > self.filled:  # first use of these rows: NaN (the headroom is touched only if used)
            m[:, self.filled: n] = np.nan
            self.filled = n
        return m[:, :n]

    def reset(self) -> None:
        """Back to all NaN, by writing NaN only where the last chunk wrote values."""
        m = self.flat.reshape(len(CANONICAL_CHANNELS), self.stride)
        for cis, rows in self.dirty:
            for ci in cis:
                m[ci, rows] = np.nan
        self.dirty.clear()


class MatrixPool:
    """Hands out (channels x rows) matrices, reusing a few buffers.

    With ``slots=0`` every matrix is new (for callers that keep the rows).  With
    ``slots=k``, at most k buffers exist: :meth:`take` waits until one is given back with
    :meth:`release` (the writer thread does so once a chunk is written).  The compiled
    assembly (``kernels.assemble_rows``) writes every cell of a chunk's rows, so it
    takes its matrix unfilled; the numpy one writes only the samples, into a NaN-filled
    matrix: a buffer's rows are filled with NaN once, when a chunk first uses them, and
    on release only the entries the chunk wrote are set back to NaN.
    """

    def __init__(self, slots: int = 0) -> None:
        self.slots = slots
        self._made = 0
        self._free: queue.Queue = queue.Queue()

    def take(self, n: int, fill: bool = True) -> tuple[np.ndarray, Slot | None]:
        """A matrix of shape (len(CANONICAL_CHANNELS), n), each channel's row contiguous,
        NaN-filled unless ``fill`` is False, and the buffer to :meth:`release` when it is
        no longer used (None with slots=0).  Whoever writes samples into a filled matrix
        records them in the buffer's ``dirty`` list (:meth:`RowParts.build` does)."""
        rows = len(CANONICAL_CHANNELS)
        if self.slots == 0:
            return (np.full((rows, n), np.nan) if fill else np.empty((rows, n))), None
        if self._made < self.slots and self._free.empty():
            slot = Slot(n + n // 8 + 1)  # headroom: chunks differ a little in rows
            self._made += 1
        else:
            slot = self._free.get()
            if slot.stride < n:
                slot = Slot(n + n // 8 + 1)
        return slot.matrix(n, fill), slot

    def release(self, buffer: Slot | None) -> None:
        """Give a buffer from :meth:`take` back for reuse (set back to NaN first)."""
        if buffer is not None:
            buffer.reset()
            self._free.put(buffer)
