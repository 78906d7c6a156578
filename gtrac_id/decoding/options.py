"""The options of a decode, apart from the pipeline: the command line and the cache's
look-up build and key on them without importing numpy or the decode path."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

from gtrac_id.can import DEFAULT_CHUNK_FRAMES
from gtrac_id.errors import UsageError

if TYPE_CHECKING:
    from gtrac_id.geo import LocalFrame

__all__ = ["DecodeOptions", "parse_source_option"]


def parse_source_option(text: str) -> tuple[int, int]:
    """Parse ``--source PGN=SA`` (decimal or 0x-hex) into (pgn, source address)."""
    try:
        pgn_text, sa_text = text.split("=", 1)
        pgn, sa = int(pgn_text, 0), int(sa_text, 0)
    except ValueError:
        raise UsageError(f"--source {text!r}: expected PGN=SA, e.g. 129025=0x1C") from None
    if not (0 <= pgn < 1 << 18 and 0 <= sa <= 255):
        raise UsageError(f"--source {text!r}: PGN must be 0..262143 and SA 0..255")
    return pgn, sa


@dataclass
class DecodeOptions:
    """Options of a decode.

    Attributes
    ----------
    dbc : sequence of Path
        Extra DBC files that add or override messages (by PGN).
    channel : str or None
        Keep only this bus of a multi-bus log (the name the log gives it).
    sources : dict of int to int
        PGN -> source address: take that PGN's channels only from that address.
    chunk_frames : int
        Frames per chunk read.
    frame : LocalFrame or None
        Reference of x_m/y_m; default the first valid fix of the log.
    """

    dbc: Sequence[Path] = ()
    channel: str | None = None
    sources: dict[int, int] = field(default_factory=dict)
    chunk_frames: int = DEFAULT_CHUNK_FRAMES
    frame: LocalFrame | None = None
