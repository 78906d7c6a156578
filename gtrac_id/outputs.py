"""How gtrac-id writes every file it outputs: whole or not at all, never through a
symbolic link, never over one of the command's own inputs.

Every output (decoded parquet, CSV and MCAP, logs written by ``simulate``, ``record`` and
``drive``, dataset partitions, cache entries, JSON, YAML, URDF, SDF, FMU, HTML and PDF)
is written the way git writes its objects and rsync its files:

1. A temporary file is created *exclusively* in the target's own folder
   (``O_CREAT | O_EXCL | O_NOFOLLOW``: the semantics of :func:`tempfile.mkstemp`, with
   the permissions of an ordinary new file, 0666 less the umask), under a name no other
   run can share: ``.<target name>.<12 random hex digits>.gtrac-id-tmp``.  A symbolic
   link or file planted at any name is never opened: creation fails on it and another
   name is drawn.  Dataset readers (pyarrow, pandas, dask, Spark) skip names that start
   with a dot.
2. The data goes into that file through the descriptor that created it (libraries that
   only take a path, such as pyarrow's writers, are given ``/proc/self/fd/N`` on Linux,
   which is the same open file however the folder changes); then the file is flushed
   and ``fsync``-ed.
3. ``os.replace`` gives it the target's name (``rename(2)``: atomic on POSIX file
   systems and on NTFS), and the folder is ``fsync``-ed where the OS allows it (not on
   Windows), so that the rename itself survives a power cut.

A reader therefore finds the previous file or the new one, never a part.  A run that
fails or is interrupted removes its temporary file and leaves the previous output as it
was (or nothing, where there was none); a run killed by SIGKILL or a power cut can leave
only its temporary file, whose name ends in ``.gtrac-id-tmp``, never a partial target.
Two runs writing the same target each write their own temporary file; the one that
renames last wins, and both outputs were complete.

**A symbolic link as the target** is replaced by the new file, as git and rsync do: the
rename replaces the link itself, and the file it pointed to is left untouched.  (A link
to one of the command's inputs is refused first, below.)  A folder as the target is an
error before anything is written.  A target that exists and is no regular file (a device
such as ``/dev/null`` or ``/dev/full``, a FIFO, a socket, or a link to one), and the
names in ``/dev`` and ``/proc`` (``/dev/stdout``), are written into directly, as a shell
redirection would: they cannot be replaced, and a pipe keeps nothing to protect.

**Inputs are never written over.**  An output that is the same file as one of the
command's inputs (:func:`os.path.samefile`: the same device and inode, so also through
symbolic links and hard links) is refused with one line before any work
(:class:`~gtrac_id.errors.UsageError`).  Inputs are given to :class:`AtomicOutput` as
``inputs=``, or registered for a command with :func:`protect_inputs`.
"""

from __future__ import annotations

import errno as _errno
import os
import stat
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Iterable, Iterator

from gtrac_id.errors import GtracError, UsageError, os_error_line

__all__ = [
    "TEMP_SUFFIX",
    "AtomicOutput",
    "atomic_output",
    "commit_together",
    "replace_atomically",
    "protect_inputs",
    "check_not_input",
    "make_folder",
    "os_error_line",
    "note_interrupt",
    "clear_interrupt",
    "interrupted",
    "signals_held",
    "raise_interrupt",
]

#: The end of every temporary file's name (``.<target>.<random>.gtrac-id-tmp``).
TEMP_SUFFIX = ".gtrac-id-tmp"

_FLAGS = (os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
          | getattr(os, "O_BINARY", 0))
_NAME_MAX = 255
#: The inputs of the running command, (device, inode) -> the path given (:func:`protect_inputs`).
_PROTECTED: dict[tuple[int, int], str] = {}
#: Set by the command line's SIGINT/SIGTERM handler (:func:`note_interrupt`): no output is
#: committed after it, even where Python swallowed the KeyboardInterrupt (one raised in a
#: finalizer or a weakref callback is only printed as "Exception ignored").
_INTERRUPTED = False
#: How deep in :func:`signals_held` blocks the main thread is, and whether an interrupt
#: fell in one (raised when the outermost ends).
_HOLDING = 0
_HELD = False


def note_interrupt() -> None:
    """Record a Ctrl-C or SIGTERM: from now on :meth:`AtomicOutput.commit` raises
    KeyboardInterrupt (and removes its temporary file) instead of renaming."""
    global _INTERRUPTED
    _INTERRUPTED = True


def clear_interrupt() -> None:
    """Forget a recorded interrupt: for commands whose Ctrl-C is their normal stop
    (``record``, ``drive``, ``twin`` close their recording whole)."""
    global _INTERRUPTED, _HELD
    _INTERRUPTED = False
    _HELD = False


def interrupted() -> bool:
    """Whether :func:`note_interrupt` was called (and not cleared)."""
    return _INTERRUPTED


def _identity(path: str | os.PathLike) -> tuple[int, int] | None:
    try:
        st = os.stat(path)  # follows links: a link to an input is that input
    except (OSError, ValueError):
        return None
    return st.st_dev, st.st_ino


def check_not_input(path: str | os.PathLike, inputs: Iterable[str | os.PathLike] = ()) -> None:
    """Refuse to write ``path`` if it is the same file as one of ``inputs`` or of the
    inputs :func:`protect_inputs` registered (also through symbolic and hard links).

    Raises
    ------
    UsageError
        ``path`` is one of them.
    """
    target = _identity(path)
    if target is None:  # nothing there yet: no input
        return
    given = _PROTECTED.get(target)
    if given is None:
        for p in inputs:
            if p is not None and _identity(p) == target:
                given = str(p)
                break
    if given is not None:
        same = "" if os.path.abspath(given) == os.path.abspath(path) else f" ({given})"
        raise UsageError(f"is an input of this command{same}: refusing to write over it", path)


@contextmanager
def protect_inputs(paths: Iterable[str | os.PathLike | None]) -> Iterator[None]:
    """Within the block, every :class:`AtomicOutput` refuses to write over these files.

    A command registers the files it reads (logs, parameters, manifest, DBC, scenario);
    paths that do not exist are skipped.  Not seen by worker processes: their own work
    passes its inputs as ``inputs=``.
    """
    added = []
    for p in paths:
        if p is None:
            continue
        key = _identity(p)
        if key is not None and key not in _PROTECTED:
            _PROTECTED[key] = str(p)
            added.append(key)
    try:
        yield
    finally:
        for key in added:
            _PROTECTED.pop(key, None)


def _temporary_name(name: str) -> str:
    token = os.urandom(6).hex()
    room = _NAME_MAX - len(token) - len(TEMP_SUFFIX) - 2
    return f".{name[:room]}.{token}{TEMP_SUFFIX}"


def _fsync_folder(folder: str) -> None:
    """fsync a folder (its entries), where the OS lets a folder be opened (not Windows)."""
    if sys.platform.startswith("win"):
        return
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems refuse a folder's fsync (EINVAL): the rename is done
        pass
    finally:
        os.close(fd)


class AtomicOutput:
    """One output being written: a temporary file beside ``path`` that :meth:`commit`
    renames onto it, or :meth:`abort` removes (see the module doc).

    Used as a context manager it commits when the block ends normally and aborts when it
    raises (KeyboardInterrupt too).  :meth:`open` gives a file object on the temporary
    file; :attr:`native_path` a path to it for libraries that open files themselves.

    Parameters
    ----------
    path : str or Path
        The target.  Its folder is created if ``make_parents`` (default).
    inputs : iterable of paths
        Files the target must not be (see :func:`check_not_input`).

    Raises
    ------
    UsageError
        ``path`` is one of the inputs.
    IsADirectoryError
        ``path`` is a folder.
    OSError
        The temporary file cannot be created (its ``filename`` is the target's).
    """

    def __init__(self, path: str | os.PathLike, *, inputs: Iterable[str | os.PathLike] = (),
                 make_parents: bool = True) -> None:
        self.path = Path(path)
        self.done = True  # nothing to clean up until the file exists
        self.fd = -1
        self._files: list[IO] = []
        check_not_input(self.path, inputs)
        if self.path.is_dir() and not self.path.is_symlink():
            raise IsADirectoryError(_errno.EISDIR, os.strerror(_errno.EISDIR), str(self.path))
        #: Written in place: a device, FIFO or socket, or a name in /dev or /proc (see the module doc).
        self.direct = _special(self.path)
        folder = self.path.parent
        if self.direct:
            try:
                self.fd = os.open(self.path, os.O_WRONLY | os.O_TRUNC | getattr(os, "O_NOCTTY", 0)
                                  | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0))
            except OSError as exc:
                raise _named(exc, self.path) from None
            self.tmp = self.path
            self.done = False
            return
        if make_parents:
            make_folder(folder)
        created = False
        try:
            # the file and this object's knowledge of it come together: a Ctrl-C right
            # after the creation is delivered once the object can remove it again
            with signals_held():
                while True:
                    tmp = folder / _temporary_name(self.path.name)
                    try:
                        fd = os.open(tmp, _FLAGS, 0o666)
                        break
                    except FileExistsError:  # a name taken (or planted): draw another
                        continue
                self.fd, self.tmp, self.done = fd, tmp, False
                created = True
        except BaseException as exc:
            if created:
                self.abort()
            if isinstance(exc, OSError):
                raise _named(exc, self.path) from None
            raise

    @property
    def native_path(self) -> str:
        """A path that opens the temporary file itself: ``/proc/self/fd/N`` on Linux (the
        open file, whatever happens to its name; kept by a forked child), else its name."""
        proc = f"/proc/self/fd/{self.fd}"
        if sys.platform.startswith("linux") and os.path.exists(proc):
            return proc
        return str(self.tmp)

    def open(self, mode: str = "wb", *, encoding: str | None = None, newline: str | None = None,
             buffering: int = -1) -> IO:
        """A file object writing the temporary file (closing it does not end the output)."""
        if "b" not in mode and encoding is None:
            encoding = "utf-8"
        f = os.fdopen(self.fd, mode, buffering=buffering, encoding=encoding, newline=newline, closefd=False)
        raw = getattr(f, "raw", None) or getattr(getattr(f, "buffer", None), "raw", None)
        if raw is not None:  # named by the target, not a descriptor: libraries read ``name`` (a TRC header)
            try:
                raw.name = str(self.path)
            except (AttributeError, TypeError):
                pass
        self._files.append(f)
        return f

    def commit(self) -> Path:
        """Flush, fsync, close and rename the temporary file onto the target; fsync the
        folder.  On an error the temporary file is removed and the target left as it was."""
        commit_together(self)
        return self.path

    def _flush(self) -> None:
        """Everything but the rename: flush, fsync and close the file (aborts on an error)."""
        try:
            if _INTERRUPTED:  # a Ctrl-C that Python may have swallowed: nothing is committed after it
                raise KeyboardInterrupt
            for f in self._files:
                if not f.closed:
                    f.flush()
                    f.close()
            if not self.direct:
                os.fsync(self.fd)
            os.close(self.fd)
            self.fd = -1
        except BaseException as exc:
            self.abort()
            if isinstance(exc, OSError):
                raise self.named(exc) from None
            raise

    def abort(self) -> None:
        """Remove the temporary file; the target stays as it was.  Never raises."""
        if self.done:
            return
        self.done = True
        with signals_held(deliver=False):  # a second Ctrl-C must not leave the temporary file behind
            for f in self._files:
                try:
                    if not f.closed:
                        f.close()
                except Exception:  # noqa: BLE001 - a stream that cannot close (a full disk): it goes anyway
                    pass
            if self.fd >= 0:
                try:
                    os.close(self.fd)
                except OSError:
                    pass
                self.fd = -1
            if not self.direct:
                try:
                    os.unlink(self.tmp)
                except OSError:
                    pass

    def named(self, exc: BaseException) -> BaseException:
        """``exc`` naming the target where it names the temporary file (or, for an
        OSError, nothing): what the user asked for is the file they know."""
        if isinstance(exc, OSError):
            return _named(exc, self.path)
        path = getattr(exc, "path", None)
        if isinstance(exc, GtracError) and isinstance(path, str) and (
                path == str(self.tmp) or path.endswith(TEMP_SUFFIX) or path.startswith("/proc/self/fd/")):
            exc.path = str(self.path)
        return exc

    def __enter__(self) -> AtomicOutput:
        return self

    def __exit__(self, kind, exc, tb) -> None:
        if kind is None:
            self.commit()
            return
        self.abort()
        if exc is not None:
            self.named(exc)

    def __del__(self) -> None:  # an output never committed (a bug or an abandoned object)
        if not getattr(self, "done", True):
            self.abort()


def make_folder(folder: str | os.PathLike) -> Path:
    """Make a folder and its parents (as ``mkdir -p``); where a part of the path is a file,
    the error names that part: ``out/a.txt: Not a directory``."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        for part in (folder, *folder.parents):
            if part.exists() and not part.is_dir():
                raise NotADirectoryError(_errno.ENOTDIR, os.strerror(_errno.ENOTDIR), str(part)) from None
        raise
    return folder


def _special(path: Path) -> bool:
    """Whether ``path`` is written in place: it exists and is no regular file or folder
    (following links), or it is a name in /dev or /proc."""
    try:
        mode = os.stat(path).st_mode
    except (OSError, ValueError):
        return False
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        return True
    parent = os.path.realpath(os.path.dirname(os.path.abspath(path)))
    return parent == "/dev" or parent.startswith(("/dev/", "/proc/"))


def commit_together(*outputs: AtomicOutput) -> None:
    """Commit several outputs as one (a report's HTML and PDF): each is flushed and
    fsync-ed first (an error or Ctrl-C then leaves every target as it was), then all are
    renamed with SIGINT and SIGTERM held back, so that an interrupt cannot fall between
    the renames (it is delivered after them)."""
    pending = [o for o in outputs if not o.done]
    try:
        for o in pending:
            o._flush()
    except BaseException:
        for o in pending:
            o.abort()
        raise
    with signals_held():
        for i, o in enumerate(pending):
            if o.direct:
                o.done = True
                continue
            try:
                os.replace(o.tmp, o.path)  # replaces a link at the target, never follows it
            except OSError as exc:
                for rest in pending[i:]:
                    rest.abort()
                raise _named(exc, o.path) from None
            o.done = True
    for folder in dict.fromkeys(str(o.path.parent) or "." for o in pending if not o.direct):
        _fsync_folder(folder)


@contextmanager
def signals_held(*, deliver: bool = True) -> Iterator[None]:
    """Ctrl-C and SIGTERM held back within the block, for steps an interrupt must not cut
    in two (the renames of several outputs, the clean-up of a temporary file, the start
    of a pool's worker processes).

    A signal sent to the process may be taken by any of its threads, so a thread's signal
    mask cannot hold it; Python runs every handler in the main thread, so the command
    line's handler (:func:`raise_interrupt`) holds it instead: within the block it only
    notes it, and the block's end raises KeyboardInterrupt (``deliver``; else it stays
    noted, and the command line raises it when the command returns).  Where no such
    handler is installed (a library call), the main thread's mask holds the signals
    (POSIX).
    """
    global _HOLDING, _HELD
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    mask = getattr(signal, "pthread_sigmask", None)
    old = mask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM}) if mask is not None else None
    _HOLDING += 1
    try:
        yield
    finally:
        _HOLDING -= 1
        if mask is not None:
            mask(signal.SIG_SETMASK, old)
        if deliver and _HOLDING == 0 and _HELD:
            _HELD = False
            raise KeyboardInterrupt


def raise_interrupt() -> None:
    """What the command line's SIGINT and SIGTERM handler does: note the interrupt
    (:func:`note_interrupt`), and raise KeyboardInterrupt now, or at the end of the
    :func:`signals_held` block it falls in."""
    global _HELD
    note_interrupt()
    if _HOLDING:
        _HELD = True
        return
    raise KeyboardInterrupt


def _named(exc: OSError, target: Path) -> OSError:
    """``exc`` naming the target instead of the temporary file (or nothing)."""
    name = exc.filename
    if name is None or (isinstance(name, str) and (name.endswith(TEMP_SUFFIX) or name.startswith("/proc/self/fd/"))):
        try:
            exc.filename = str(target)
        except (AttributeError, TypeError):
            pass
    return exc


@contextmanager
def atomic_output(path: str | os.PathLike, mode: str = "wb", *, encoding: str | None = None,
                  newline: str | None = None, inputs: Iterable[str | os.PathLike] = ()) -> Iterator[IO]:
    """Write ``path`` whole or not at all: a file object on a temporary file beside it,
    renamed onto it when the block ends normally, removed when it raises.

    ``mode`` is ``"wb"`` or ``"w"`` (text: UTF-8 unless ``encoding``).  See
    :class:`AtomicOutput` for ``inputs`` and the errors.
    """
    with AtomicOutput(path, inputs=inputs) as out:
        yield out.open(mode, encoding=encoding, newline=newline)


def replace_atomically(path: str | os.PathLike, data: bytes | str, *, encoding: str = "utf-8",
                       inputs: Iterable[str | os.PathLike] = ()) -> Path:
    """Write ``data`` (bytes, or text in ``encoding``) to ``path`` as :func:`atomic_output`
    does; returns the path."""
    if isinstance(data, str):
        data = data.encode(encoding)
    with AtomicOutput(path, inputs=inputs) as out:
        view = memoryview(data)
        while view:
            view = view[os.write(out.fd, view):]
    return out.path

