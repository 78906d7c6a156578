"""The one exception tree of gtrac-id.

Every error the toolkit raises on purpose derives from :class:`GtracError`.  The CLI
prints ``error: <file>: <problem>`` on one line for these and exits with status 2;
``--debug`` shows the traceback instead.
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "GtracError",
    "LogFormatError",
    "UnreadableLogError",
    "DbcError",
    "ParamsError",
    "UsageError",
    "BusError",
]


class GtracError(Exception):
    """Base class of every error raised by gtrac-id.

    Parameters
    ----------
    message : str
        What went wrong, in one line.
    path : str or Path, optional
        The file the problem is about; the CLI puts it before the message.
    """

    def __init__(self, message: str, path: str | Path | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.path = None if path is None else str(path)

    def __str__(self) -> str:
        if self.path is None:
            return self.message
        return f"{self.path}: {self.message}"


class LogFormatError(GtracError):
    """A log's format is unknown or cannot be told from its suffix or content."""


class UnreadableLogError(GtracError):
    """A log is missing, is a directory, cannot be opened, or holds no readable frame."""


class DbcError(GtracError):
    """A DBC file cannot be loaded or does not describe J1939 messages."""


class ParamsError(GtracError):
    """A parameters file or a --fix/--prior option is invalid."""


class UsageError(GtracError):
    """A command-line option or argument combination is invalid."""


class BusError(GtracError):
    """A live CAN bus cannot be opened, or fails while the twin, driver or recorder runs."""
