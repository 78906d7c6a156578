"""The ``gtrac-id`` command line: one entry point, one module per subcommand.

Each subcommand lives in ``gtrac_id/commands/<name>.py`` and is imported only when it
runs, so that ``gtrac-id decode`` does not pay for the imports of ``fit`` or
``report``.  A subcommand module provides ``build_parser(prog) -> ArgumentParser`` and
``run(args) -> int``.

Exit status and the one line on stderr (``--debug``, anywhere on the command line, shows
the traceback instead):

* 0: done.
* 1: an OS error, ``error: <file>: <reason>`` (``error: out/m.json: No space left on
  device``); a fit that did not converge (its result is not written under ``-o``); or a
  bug of gtrac-id, ``error: internal error: ...``.
* 2: an error the toolkit raises on purpose (:class:`gtrac_id.errors.GtracError`: a bad
  log, option, parameters file or manifest), ``error: <file>: <problem>``; argparse's own
  usage errors.
* 130: interrupted by Ctrl-C or SIGTERM, ``error: interrupted``; every output is left as
  it was (or absent), never partly written (:mod:`gtrac_id.outputs`).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import sys
import threading
from typing import Sequence

from gtrac_id import __version__, outputs
from gtrac_id.errors import GtracError

# The subcommands' modules are imported by name when they run (importlib, in _run), on
# purpose: `gtrac-id --help` and each command's start-up pay only for what they use.

__all__ = ["main", "COMMANDS"]

#: Subcommand name -> (module under gtrac_id.commands, one-line help).
COMMANDS: dict[str, tuple[str, str]] = {
    "decode": ("decode", "decode CAN logs into canonical channels (parquet/csv) with a summary"),
    "simulate": ("simulate", "simulate a test scenario on the built-in model and write the whole bus to a log"),
    "metrics": ("metrics", "find the test in each log and compute its validation metrics (JSON or table)"),
    "compare": ("compare", "compare a real and a twin log of the same test (Table 1, heading, radius)"),
    "fit": ("fit", "identify the model's parameters from logs (CasADi multiple shooting, IPOPT)"),
    "report": ("report", "write the HTML (and PDF) validation report of real against twin logs"),
    "export": ("export", "export fitted parameters to JSON, YAML, URDF, SDF, the twin config or an FMU"),
    "twin": ("twin", "run the built-in model as the tractor's nodes on a live CAN bus"),
    "drive": ("drive", "play a test scenario on a CAN bus as the automation computer"),
    "record": ("record", "record a CAN bus to a log file (candump, ASC, BLF, MCAP)"),
}

#: Commands that make no large matrix products: run with one OpenBLAS thread.
SERIAL_BLAS_COMMANDS = frozenset({"decode"})


def _top_parser() -> argparse.ArgumentParser:
    lines = "\n".join(f"  {name:<10} {text}" for name, (_, text) in COMMANDS.items())
    parser = argparse.ArgumentParser(
        prog="gtrac-id",
        description="Validate the AMX G-trac digital twin against CAN logs and identify its parameters.",
        epilog=f"commands:\n{lines}\n\nRun 'gtrac-id COMMAND --help' for a command's options.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"gtrac-id {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    parser.add_argument("command", nargs="?", help="the subcommand to run")
    return parser


def _exit_now(status: int) -> None:
    """End the process with ``status`` at once, skipping the interpreter's teardown.

    Freeing numpy's and pyarrow's modules and buffers one by one takes 35-40 ms, a tenth
    of a million-frame decode.  Only for commands that say so (``EXIT_WITHOUT_TEARDOWN``),
    run as the program (``main()`` without ``argv``), whose files are all closed when
    ``run`` returns; not when worker processes or other threads are still alive.
    """
    if threading.active_count() > 1:
        return
    mp = sys.modules.get("multiprocessing")
    if mp is not None and mp.active_children():
        return
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(status)


def _one_line_usage_errors(parser: argparse.ArgumentParser, name: str) -> None:
    """A bad option or value of a subcommand is one line on stderr (exit status 2), as
    every other error is: ``error: argument --max-iter: expected ...``."""

    def error(message: str):
        message = message.removeprefix("argument ")  # 'error: --rate: ...', as the toolkit's own lines
        parser.exit(2, f"error: {message} (see 'gtrac-id {name} --help')\n")

    parser.error = error  # type: ignore[method-assign]


def _interrupted(*, as_program: bool) -> int:
    """The end of a command stopped by Ctrl-C or SIGTERM: one line, status 130."""
    if as_program:
        _hold_signals()  # a second Ctrl-C while the program ends: no traceback
    print("error: interrupted", file=sys.stderr)
    return 130


def _caused_by_interrupt(exc: BaseException) -> bool:
    """Whether a KeyboardInterrupt is behind ``exc``: Python wraps one raised while a
    class is being made (``__set_name__``, as in an import that Ctrl-C falls in) in a
    RuntimeError whose cause it is; other code re-raises it as its own error."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def _interrupt_seen() -> bool:
    return outputs.interrupted()


@contextlib.contextmanager
def _interrupts_noted():
    """Within the block, Ctrl-C and SIGTERM raise KeyboardInterrupt (the outputs'
    temporary files are removed, exit status 130) and are noted
    (:func:`gtrac_id.outputs.note_interrupt`), so that no output is committed after one
    even where Python swallowed the exception.  Only in the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    retry = getattr(signal, "SIGALRM", None)

    def handler(signum, frame):
        if retry is not None and _in_finalizer(frame):
            # Python would only print a KeyboardInterrupt raised in a finalizer or a weakref
            # callback ("Exception ignored in ..."): noted now, raised in a moment outside it
            outputs.note_interrupt()
            signal.setitimer(signal.ITIMER_REAL, FINALIZER_RETRY_S)
            return
        outputs.raise_interrupt()  # now, or where an output's step must not be cut in two, after it

    def again(signum, frame):
        if outputs.interrupted():
            handler(signum, frame)

    old = {}
    for name in ("SIGINT", "SIGTERM"):
        signum = getattr(signal, name, None)
        if signum is not None and (name == "SIGTERM" or signal.getsignal(signum) is signal.default_int_handler):
            old[signum] = signal.signal(signum, handler)
    if retry is not None and old and signal.getsignal(retry) in (signal.SIG_DFL, None):
        old[retry] = signal.signal(retry, again)
    try:
        yield
    finally:
        if retry in old:
            signal.setitimer(signal.ITIMER_REAL, 0)
        for signum, previous in old.items():
            signal.signal(signum, previous)
        outputs.clear_interrupt()


#: How soon an interrupt that fell in a finalizer is raised again, s.
FINALIZER_RETRY_S = 0.005


def _in_finalizer(frame) -> bool:
    """Whether ``frame`` (or one of its two callers) runs a finalizer or a weakref
    callback, where Python prints an exception instead of raising it."""
    for _ in range(3):
        if frame is None:
            return False
        code = frame.f_code
        if code.co_name == "__del__" or code.co_filename.endswith(("weakref.py", "_weakrefset.py")):
            return True
        frame = frame.f_back
    return False


def _hold_signals() -> None:
    """Ignore SIGINT and SIGTERM for the rest of the process (run as the program only):
    it is ending with its status, and a signal now would only end it with a traceback of
    the interpreter's teardown.  Ignored, not masked: a signal sent to the process may be
    taken by any of its threads, which a mask of the main thread does not cover."""
    for name in ("SIGINT", "SIGTERM"):
        signum = getattr(signal, name, None)
        if signum is not None and threading.current_thread() is threading.main_thread():
            signal.signal(signum, signal.SIG_IGN)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line and return the process exit status."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    args = [a for a in args if a != "--debug"]
    top = _top_parser()
    # The subcommand is the first argument that is not an option of the top parser.
    if not args or args[0].startswith("-"):
        top.parse_args(args)  # handles --help and --version, or complains
        top.print_help()
        return 0 if not args else 2
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        top.error(f"unknown command {name!r} (choose from {', '.join(COMMANDS)})")
    if argv is None and name in SERIAL_BLAS_COMMANDS:
        # before numpy is imported: OpenBLAS would start a thread per core that spins
        # between the few small products these commands make, taking a core from the
        # decode and writer threads (6 % of a million-frame decode's CPU); a user's
        # own setting wins
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    try:
        return _run(name, rest, debug=debug, as_program=argv is None)
    except GtracError as exc:
        if debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if debug:
            raise
        return _interrupted(as_program=argv is None)
    except BrokenPipeError:
        return 0
    except OSError as exc:  # a full disk, a folder that cannot be made: not a bug
        if debug:
            raise
        print(f"error: {outputs.os_error_line(exc)}", file=sys.stderr)
        return 1
    except Exception as exc:  # a bug of ours: still one line, unless --debug
        if debug:
            raise
        if _caused_by_interrupt(exc):
            return _interrupted(as_program=argv is None)
        print(f"error: internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)", file=sys.stderr)
        return 1


def _run(name: str, rest: list[str], *, debug: bool, as_program: bool) -> int:
    """Import, parse and run the subcommand ``name``; its exit status.  ``as_program``:
    ``main()`` runs as the program (without ``argv``)."""
    # Ctrl-C and SIGTERM are noted from here on, while the subcommand is imported too
    # (casadi, pyarrow: a second or more), so that any moment gives one line and 130
    with _interrupts_noted():
        try:
            module = importlib.import_module(f"gtrac_id.commands.{COMMANDS[name][0]}")
        except ModuleNotFoundError as exc:
            if debug or not (exc.name or "").startswith("gtrac_id.commands"):
                raise
            print(f"error: the {name!r} command is not installed in this build", file=sys.stderr)
            return 2
        parser = module.build_parser(f"gtrac-id {name}")
        _one_line_usage_errors(parser, name)
        try:
            ns = parser.parse_args(rest)
        except SystemExit as stop:  # --help (0) or a usage error (2): a status, as every other end
            return int(stop.code or 0)
        ns.debug = debug
        status = int(module.run(ns) or 0)
        if _interrupt_seen():  # a KeyboardInterrupt that Python swallowed (in a finalizer)
            raise KeyboardInterrupt
    if as_program:
        # the work is done and every output committed: a signal from now on is ignored
        # until the process ends (its status stays the command's), never a traceback
        # from the interpreter's teardown
        _hold_signals()
    if as_program and getattr(module, "EXIT_WITHOUT_TEARDOWN", False):
        _exit_now(status)
    return status
