"""The one exception tree of gtrac-id.

Every error the toolkit raises on purpose derives from :class:`GtracError`.  The CLI
prints ``error: <file>: <problem>`` on one line for these and exits with status 2;
``--debug`` shows the traceback instead.

An error of another process (a pool worker, the decode's writer process) crosses as a
:class:`RemoteFailure`: a GtracError pickles itself as the nearest class of this module
with its message and path, any other exception as its type name, text and, for an
OSError, its errno, reason and file; the worker's traceback comes back as the
:class:`RemoteError` cause of the exception raised again here.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from typing import Callable

__all__ = [
    "GtracError",
    "LogFormatError",
    "UnreadableLogError",
    "DbcError",
    "ParamsError",
    "UsageError",
    "BusError",
    "RemoteError",
    "RemoteFailure",
    "error_class_name",
    "os_error_line",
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

    def __reduce__(self):
        # The nearest class of this module (a subclass may live in a module the other
        # process does not import, or take other arguments), its message and its path:
        # Exception's own pickling keeps ``args`` (the message) only.
        return _restore, (error_class_name(self), self.message, self.path)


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


def error_class_name(exc: GtracError) -> str:
    """The name of the nearest class of this module in the exception's MRO."""
    here = sys.modules[__name__]
    for cls in type(exc).__mro__:
        if getattr(here, cls.__name__, None) is cls:
            return cls.__name__
    return "GtracError"


def _restore(class_name: str, message: str, path: str | None) -> GtracError:
    return getattr(sys.modules[__name__], class_name)(message, path)


def os_error_line(exc: OSError) -> str:
    """An OSError as ``<file>: <reason>`` (``out/m.json: No space left on device``).

    pyarrow's errors carry no errno; its ``[errno N]`` detail gives the reason then.
    """
    reason = exc.strerror
    m = re.search(r"\[errno (\d+)\]", f"{reason or ''} {exc}", re.I)
    if m:  # pyarrow: "Error writing bytes to file. Detail: [errno 28] No space left on device"
        reason = os.strerror(int(m.group(1)))
    elif not reason:
        text = str(exc)
        reason = text.splitlines()[0] if text else type(exc).__name__
    name = exc.filename
    if name is None:
        return reason
    extra = f" -> {exc.filename2}" if getattr(exc, "filename2", None) else ""
    return f"{os.fsdecode(name) if not isinstance(name, int) else name}{extra}: {reason}"


class RemoteError(Exception):
    """The traceback of another process, as the cause of the error raised again here."""

    def __init__(self, text: str) -> None:
        super().__init__(text)
        self.text = text

    def __str__(self) -> str:
        return f'\n"""\n{self.text}"""'


class RemoteFailure:
    """An exception of another process, in a form that crosses processes (it pickles).

    Attributes
    ----------
    type_name : str
        The exception's class name.
    text : str
        ``str(exc)`` (for an OSError, :func:`os_error_line`).
    traceback : str
        The traceback, formatted in the process that raised it.
    error : GtracError or None
        The toolkit's error itself (pickled as its nearest class of this module).
    os_error : tuple or None
        An OSError's (errno, reason, file name).
    """

    def __init__(self, type_name: str, text: str, traceback: str, error: GtracError | None = None,
                 os_error: tuple | None = None) -> None:
        self.type_name = type_name
        self.text = text
        self.traceback = traceback
        self.error = error
        self.os_error = os_error

    @classmethod
    def capture(cls, exc: BaseException) -> "RemoteFailure":
        """The failure of ``exc``, the exception being handled (its traceback is read)."""
        import traceback  # here, in a failing process only: 2 ms of every command's start otherwise

        tb = traceback.format_exc()
        name = type(exc).__name__
        if isinstance(exc, GtracError):
            return cls(name, exc.message, tb, error=exc)
        if isinstance(exc, OSError):  # pyarrow's I/O errors are OSErrors without an errno
            line = os_error_line(exc)
            filename = None if exc.filename is None else os.fsdecode(exc.filename)
            return cls(name, line, tb, os_error=(exc.errno, exc.strerror or line.rpartition(": ")[2], filename))
        return cls(name, str(exc), tb)

    def exception(self, internal: Callable[[RemoteFailure], BaseException], path: str | Path | None = None
                  ) -> BaseException:
        """The exception to raise here, its cause the other process's traceback.

        A GtracError and an OSError come back as such (naming ``path`` when they name no
        file); any other exception as ``internal(self)`` (a bug of the other process).
        """
        if self.error is not None:
            exc: BaseException = _restore(error_class_name(self.error), self.error.message,
                                          self.error.path if self.error.path is not None else
                                          (None if path is None else str(path)))
        elif self.os_error is not None:
            errno, strerror, filename = self.os_error
            exc = OSError(errno, strerror, filename if filename is not None else
                          (None if path is None else str(path)))
        else:
            exc = internal(self)
        exc.__cause__ = RemoteError(self.traceback)
        return exc
