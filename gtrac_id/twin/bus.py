"""What the twin, the driver and the recorder share: opening a bus, the bus clock, and
a background worker with clean start, stop and error handling.

Every bus is a python-can bus (``can.BusABC``); the caller owns it and shuts it down.
A worker never shuts down a bus it was given.

Python's cyclic garbage collector walks every object of the process in a full
collection: 40 ms measured here with CasADi, pandas and the model loaded, time in which
no thread runs, and which came once every few seconds of the twin's loop.  While any
worker runs, the objects that existed when the first one started are therefore
collected once and then frozen out of the collector's reach (:func:`gc.freeze`), so
that a collection walks only what was made since; when the last worker stops they are
handed back (:func:`gc.unfreeze`), unless someone else had frozen objects before.
``BusWorker.freeze_gc = False`` (or an instance's) leaves the collector alone.
"""

from __future__ import annotations

import contextlib
import gc
import os
import signal
import threading
import time
from typing import Any, Iterator

import can

from gtrac_id.errors import BusError, GtracError
from gtrac_id.outputs import clear_interrupt
from gtrac_id.twin.claims import Frame

__all__ = ["open_bus", "describe_bus", "one_line", "BusClock", "BusWorker", "to_message", "bus_error",
           "sigterm_as_interrupt", "wait_until", "raise_thread_priority", "fifo_policy"]


_gc_lock = threading.Lock()
_gc_users = 0
_gc_frozen = False  # frozen by the workers (not by someone else)


def _gc_hold() -> None:
    global _gc_users, _gc_frozen
    with _gc_lock:
        if _gc_users == 0 and not _gc_frozen and gc.get_freeze_count() == 0:
            gc.collect()
            gc.freeze()
            _gc_frozen = True
        _gc_users += 1


def _gc_release() -> None:
    global _gc_users, _gc_frozen
    with _gc_lock:
        _gc_users -= 1
        if _gc_users == 0 and _gc_frozen:
            gc.unfreeze()
            _gc_frozen = False


def fifo_policy() -> int:
    """``os.SCHED_FIFO``, with ``os.SCHED_RESET_ON_FORK`` where the system has it: the
    threads and processes a real-time thread starts do not inherit its priority.
    AttributeError where the system has no SCHED_FIFO (Windows, macOS)."""
    return os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)


def raise_thread_priority(fifo_priority: int = 10, nice: int = -10) -> str | None:
    """Raise the calling thread's (only its) scheduling priority as far as the system
    allows, silently: the real-time FIFO scheduler at ``fifo_priority`` (Linux, root or
    CAP_SYS_NICE), else the niceness ``nice`` (a negative one needs CAP_SYS_NICE or an
    RLIMIT_NICE that allows it), else nothing.  Returns what it got (``'SCHED_FIFO 10'``,
    ``'nice -10'``) or None.

    A thread under SCHED_FIFO runs before every ordinary process whenever it is ready, so
    it must block most of the time (the twin's loop sleeps in ``bus.recv`` but for the
    last ``spin_s`` before a deadline, and rests by itself when it has not:
    :data:`gtrac_id.twin.twin.RT_BUDGET_S`).  The kernel's real-time throttling cannot be
    counted on for that: ``/proc/sys/kernel/sched_rt_runtime_us`` equal to its period (as
    on the machines here) or -1 turns it off.  The policy is set with
    ``SCHED_RESET_ON_FORK``: a thread or process the raised thread starts (a compiler, a
    writer) runs at the ordinary priority, not at the twin's.
    """
    try:  # thread 0: the calling thread (on Linux both calls act on the thread only)
        os.sched_setscheduler(0, fifo_policy(), os.sched_param(int(fifo_priority)))
        return f"SCHED_FIFO {int(fifo_priority)}"
    except (OSError, AttributeError, ValueError):
        pass
    try:
        if os.getpriority(os.PRIO_PROCESS, 0) > nice:
            os.setpriority(os.PRIO_PROCESS, 0, int(nice))
        return f"nice {os.getpriority(os.PRIO_PROCESS, 0)}"
    except (OSError, AttributeError, ValueError):
        return None


def describe_bus(interface: str | None, channel: Any) -> str:
    """``interface channel`` as messages name a bus."""
    return f"{interface or 'can'} {channel}"


def open_bus(interface: str, channel: Any, *, bitrate: int | None = None, **kwargs: Any) -> can.BusABC:
    """A python-can bus; any failure is a one-line :class:`~gtrac_id.errors.BusError`.

    Parameters
    ----------
    interface : str
        A python-can interface name (``socketcan``, ``virtual``, ``pcan``, ``kvaser``, ...).
    channel : str
        The interface's channel (``vcan0``, ``PCAN_USBBUS1``, any name for ``virtual``).
    bitrate : int, optional
        Bit/s, for interfaces that set it (ignored by ``socketcan`` and ``virtual``, whose
        bitrate belongs to the system or to nobody).
    """
    opts = dict(kwargs)
    if bitrate is not None and interface not in ("socketcan", "virtual"):
        opts["bitrate"] = int(bitrate)
    where = describe_bus(interface, channel)
    try:
        return can.Bus(interface=interface, channel=channel, **opts)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        raise BusError(f"cannot open the bus: {one_line(exc)}", where) from None


def one_line(exc: BaseException) -> str:
    """An exception as one line of text (its type when it says nothing)."""
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def bus_error(exc: BaseException, bus: can.BusABC | None, what: str) -> BusError:
    """A bus failure as a one-line BusError naming the bus."""
    where = getattr(bus, "channel_info", None) or type(bus).__name__
    return BusError(f"bus error while {what}: {one_line(exc)}", where)


def to_message(frame: Frame, epoch_s: float) -> can.Message:
    """A :class:`~gtrac_id.twin.claims.Frame` (run time) as a 29-bit python-can message."""
    return can.Message(timestamp=epoch_s + frame.time_s, arbitration_id=frame.can_id, is_extended_id=True,
                       data=frame.data, dlc=len(frame.data))


class BusClock:
    """Bus timestamps (``can.Message.timestamp``) on a worker's run time (s from start).

    python-can gives most interfaces' timestamps in epoch seconds (``virtual``,
    ``socketcan``, ...): then a frame's run time is its reception's run time less its
    age on the wall clock (``time.time() - timestamp``), so that a wall clock slewed by
    NTP during a long run does not shift it.  An interface with another clock is
    detected on the first frame (more than 10 s away from the wall clock) and mapped by
    the smallest offset seen between reception and timestamp (the reception delay is
    never negative).
    """

    def __init__(self) -> None:
        self.mode: str | None = None
        self._offset = 0.0

    def to_run(self, timestamp: float | None, received_s: float, wall_s: float | None = None) -> float:
        """The run time of a frame stamped ``timestamp``, received at run time
        ``received_s`` and wall time ``wall_s`` (default now)."""
        if not timestamp:
            return received_s
        wall = time.time() if wall_s is None else wall_s
        if self.mode is None:
            self.mode = "epoch" if abs(wall - timestamp) < 10.0 else "offset"
            self._offset = received_s - timestamp
        if self.mode == "epoch":
            return received_s - (wall - timestamp)
        self._offset = min(self._offset, received_s - timestamp)
        return timestamp + self._offset


class BusWorker:
    """A loop on a bus in a background thread: ``start()``, ``stop()``, ``with``.

    Subclasses implement :meth:`_run` (checking :attr:`_stopping`).  A python-can error
    or an OSError ends the loop and is kept as a one-line BusError, which :meth:`stop`
    raises (and :attr:`error` holds); any other exception is a bug and :meth:`stop`
    raises it as it is.
    """

    thread_name = "gtrac-id bus worker"
    #: Keep the process's objects out of the garbage collector's full collections while
    #: running (module docstring).
    freeze_gc = True

    def __init__(self, bus: can.BusABC) -> None:
        if not isinstance(bus, can.BusABC):
            raise GtracError(f"{bus!r} is not a python-can bus (can.BusABC)")
        self.bus = bus
        self._stopping = threading.Event()
        self._done = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self._raised = False
        self.tx_errors = 0
        self._fail_since: float | None = None
        self.epoch_s = float("nan")
        self.monotonic0 = float("nan")
        self._gc_held = False

    # -- lifecycle

    def start(self):
        """Start the loop in a background thread; returns self."""
        if self._thread is not None:
            raise GtracError(f"{type(self).__name__} already started")
        self._thread = threading.Thread(target=self._main, name=self.thread_name, daemon=True)
        self._gc_held = bool(self.freeze_gc)
        if self._gc_held:
            _gc_hold()  # before the clock starts: the first collection takes its time
        self.monotonic0 = time.monotonic()
        self.epoch_s = time.time()
        self._thread.start()
        return self

    def _main(self) -> None:
        try:
            self._run()
        except BusError as exc:
            self.error = exc
        except (can.CanError, OSError) as exc:
            # an output file's error (it names the file) stays an OSError: one line, exit 1
            file_error = isinstance(exc, OSError) and exc.filename is not None
            self.error = exc if file_error else bus_error(exc, self.bus, "running")
        except BaseException as exc:  # a bug: handed to stop()
            self.error = exc
        finally:
            try:
                self._finish()
            except BaseException as exc:  # writers closing a file
                if self.error is None:
                    file_error = isinstance(exc, OSError) and exc.filename is not None
                    self.error = exc if not isinstance(exc, OSError) or file_error else BusError(one_line(exc))
            if self._gc_held:
                self._gc_held = False
                _gc_release()
            self._done.set()

    def _run(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _finish(self) -> None:
        """Called once in the worker thread when the loop ends (close files)."""

    @property
    def running(self) -> bool:
        """Whether the loop runs."""
        return self._thread is not None and not self._done.is_set()

    def now(self) -> float:
        """Run time, s since :meth:`start` (monotonic clock)."""
        return time.monotonic() - self.monotonic0

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until the loop ends by itself (an error, or the work is done); True if it did."""
        if self._thread is None:
            raise GtracError(f"{type(self).__name__} not started")
        return self._done.wait(timeout)

    def stop(self, timeout: float = 5.0, *, raise_error: bool = True) -> None:
        """End the loop and wait for it (at most ``timeout`` s); then raise its error, if any.

        Safe to call more than once and before :meth:`start`.
        """
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                raise GtracError(f"{type(self).__name__} did not stop within {timeout:g} s")
        if raise_error and self.error is not None and not self._raised:
            self._raised = True
            raise self.error

    def __enter__(self):
        return self.start()

    def __exit__(self, exc_type, exc, tb) -> None:
        self.stop(raise_error=exc_type is None)

    # -- helpers for loops

    #: Sending may fail this long (s) before the loop gives up with a BusError.
    tx_failure_limit_s = 0.1
    send_timeout_s = 0.005

    def _send_frame(self, frame: Frame) -> bool:
        """Send one frame; a failure is counted and tolerated for
        :attr:`tx_failure_limit_s` without a success in between, then it is a BusError.
        Returns whether the frame went out."""
        now = self.now()
        try:
            self.bus.send(to_message(frame, self.epoch_s), timeout=self.send_timeout_s)
        except (can.CanError, OSError) as exc:
            self.tx_errors += 1
            if self._fail_since is None:
                self._fail_since = now
            elif now - self._fail_since > self.tx_failure_limit_s:
                raise bus_error(exc, self.bus, "sending") from None
            return False
        self._fail_since = None
        return True

    def _sleep_recv(self, until_s: float, cap_s: float = 0.05) -> can.Message | None:
        """Wait for a frame until run time ``until_s`` (at most ``cap_s``): the deadline
        wait of the loops, woken early by the bus."""
        wait = until_s - self.now()
        try:
            return self.bus.recv(timeout=min(max(wait, 0.0), cap_s))
        except (can.CanError, OSError) as exc:
            raise bus_error(exc, self.bus, "receiving") from None


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM (a service manager's stop) ends a command as Ctrl-C does."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "SIGTERM"):
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def wait_until(worker: BusWorker, duration_s: float | None, tick_s: float = 0.25, on_tick=None) -> str:
    """Block until ``worker`` ends, ``duration_s`` passes or Ctrl-C; returns why:
    ``'done'``, ``'duration'`` or ``'interrupted'``."""
    try:
        while True:
            left = None if duration_s is None else duration_s - worker.now()
            if left is not None and left <= 0:
                return "duration"
            if worker.wait(tick_s if left is None else min(tick_s, left)):
                return "done"
            if on_tick is not None:
                on_tick()
    except KeyboardInterrupt:
        # Ctrl-C is these commands' stop: what they record is closed whole, not discarded
        clear_interrupt()
        return "interrupted"
