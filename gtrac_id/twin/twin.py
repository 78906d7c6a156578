"""``Twin(bus, params)``: the built-in model as the tractor's nodes on a live python-can bus.

    import can
    from gtrac_id.twin import Twin

    bus = can.Bus(interface="virtual", channel="test")
    with Twin(bus, "params.json") as twin:     # start(): claims within a millisecond
        ...                                    # drive it as the automation computer would
    # stop(): the loop ends, the bus stays open (it is the caller's)

The loop runs :class:`gtrac_id.twin.node.TwinNode` in real time in a background thread.
Every deadline is computed from the start on the monotonic clock (never by adding up
sleeps).  The work comes before the deadline, so that the deadline itself only sends:

1. each message is built ``lead_s`` (default 2 ms, at most
   :data:`~gtrac_id.twin.node.MAX_LEAD_S`) before its first frame is due
   (:meth:`TwinNode.prepare`: the model stepped to the message's time, the frames
   encoded and queued);
2. the loop waits in ``bus.recv(timeout)`` until ``spin_s`` (default 0.2 ms) before the
   next queued frame's time, so a frame that arrives wakes it at once; it hands every
   received frame to the node with its bus timestamp (mapped onto the run's clock by
   :class:`gtrac_id.twin.bus.BusClock`).  Within :data:`GUARD_S` (0.5 ms) of a frame's
   time nothing else starts (no build, no received frame taken: about 0.25 ms and
   0.15 ms of work); one message is built at a time, then the deadlines are looked at
   again;
3. the last ``spin_s`` is waited out by polling the monotonic clock (a sleep wakes up
   later than its timeout by the scheduler's latency, 0.13 ms typical here), and the
   queued frames go out with ``bus.send``.  The twin's frame times are about 265 a
   second (its messages staggered by their offsets), so the polling costs at most 5 % of
   a core (0.2 ms each); a longer stretch would cost more than it buys once the thread
   runs at a raised priority, whose wake-up is then typically 0.1 ms late.

The loop's thread (only it) is raised as far as the system permits (``realtime=True``,
the default; silently): SCHED_FIFO at :data:`DEFAULT_RT_PRIORITY`, else a niceness of
:data:`DEFAULT_NICE`, else nothing, so that other processes that keep every core busy
do not delay its wake-ups.  Python's interpreter lock is the limit of that: another
thread of the same process that the system preempts while it holds the lock stalls the
twin whatever its priority, so the whole process under ``chrt -f`` is what meets 1 ms
under full load when other busy threads share it (docs/twin.md, Timing).

What building ahead means for the commands and the watchdog (a command stamped after a
message was built acts from the model's next step, at most the lead plus one step after
its bus time; the watchdog may decide up to the lead before its expiry, never after it):
:mod:`gtrac_id.twin.node`.  ``lead_s=0`` builds each message at its deadline, as the
twin did before.

Errors: a frame that cannot be sent is dropped and counted; when sending has failed for
:data:`TX_FAILURE_LIMIT_S` without a success in between, or receiving fails, the loop
ends and :meth:`Twin.stop` raises a one-line :class:`gtrac_id.errors.BusError`.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections import deque
from pathlib import Path

import can
import numpy as np

from gtrac_id.bus.encode_channels import ChannelNoise
from gtrac_id.errors import ParamsError, UsageError
from gtrac_id.model.params import Params, ParamsFile, load_params
from gtrac_id.twin.bus import BusClock, BusWorker, fifo_policy, one_line, raise_thread_priority
from gtrac_id.twin.claims import Frame
from gtrac_id.twin.node import MAX_LEAD_S, TwinNode

__all__ = ["Twin", "TX_FAILURE_LIMIT_S", "DEFAULT_LEAD_S", "DEFAULT_SPIN_S", "GUARD_S", "DEFAULT_RT_PRIORITY",
           "resolve_params"]

#: Sending may fail this long (s) before the twin gives up with a BusError.
TX_FAILURE_LIMIT_S = BusWorker.tx_failure_limit_s
#: How long before its time each message is built, s.
DEFAULT_LEAD_S = MAX_LEAD_S
#: The last stretch before a frame's time that the loop polls the clock instead of sleeping, s.
DEFAULT_SPIN_S = 0.0002
#: Nothing else (building, taking received frames) starts this close before a frame's time, s.
GUARD_S = 0.0005
_MAX_SPIN_S = 0.002
#: ``realtime=True``: the loop's thread under SCHED_FIFO at this priority where permitted.
DEFAULT_RT_PRIORITY = 10
#: ``realtime=True`` where SCHED_FIFO is not permitted: the loop's thread at this niceness where permitted.
DEFAULT_NICE = -10
_MAX_DRAIN = 64  # frames taken off the bus before the next deadline is looked at again
#: Under SCHED_FIFO, the longest the loop runs without blocking before it sleeps
#: :data:`RT_REST_S` (a flooded bus, a model slower than real time): the kernel's own
#: real-time throttling is off on many machines, and a real-time thread that never
#: blocks takes its core from every ordinary process, s.
RT_BUDGET_S = 0.05
#: The rest the loop takes when it used up :data:`RT_BUDGET_S`, s.
RT_REST_S = 0.002
_BLOCKED_S = 0.0001  # a receive that took this long blocked (it was not handed a waiting frame)


def resolve_params(params, model: str | None = None, transmission: str | None = None):
    """``(Params, model, transmission)`` from a params file path, a ParamsFile, a Params or None.

    ``model`` and ``transmission`` given here win over the file's; the defaults are
    ``dynamic-linear`` and ``cvt``.
    """
    if params is None:
        return Params(), model or "dynamic-linear", transmission or "cvt"
    if isinstance(params, (str, os.PathLike)):
        params = load_params(Path(params))
    if isinstance(params, ParamsFile):
        return (params.params, model or params.model or "dynamic-linear",
                transmission or getattr(params, "transmission", None) or "cvt")
    if isinstance(params, Params):
        return params, model or "dynamic-linear", transmission or "cvt"
    raise ParamsError(f"params must be a gtrac-id/params/1 file or a gtrac_id.model.Params, not {type(params).__name__}")


class Twin(BusWorker):
    """The tractor's nodes on ``bus``, driven by the built-in model in real time.

    Parameters
    ----------
    bus : can.BusABC
        Any python-can bus (the caller keeps it and shuts it down).
    params : str, Path, ParamsFile or Params, optional
        A ``gtrac-id/params/1`` file or the parameters (default: the model's defaults).
    model : {'kinematic', 'dynamic-linear', 'dynamic-lugre'}, optional
        Default: the file's, else ``dynamic-linear``.
    transmission : {'cvt', 'stepped'}, optional
        Default: the file's, else ``cvt``.
    rate_hz : float
        Model steps per second (1000: the simulator's 1 ms step).
    seed : int, optional
        Seed of the sensor noise.
    noise : bool or ChannelNoise
        Sensor noise before quantisation (True: the G-trac's typical noise).
    origin : LocalFrame, optional
        Where the tractor stands at start (default Kundl, as ``gtrac-id simulate``).
    stop_decel_mps2 : float
        Deceleration of the controlled stop after the command watchdog, m/s^2.
    send_timeout_s : float
        How long one ``bus.send`` may wait for room in the transmit queue, s.
    lead_s : float
        How long before its time each message is built, s (0 to
        :data:`~gtrac_id.twin.node.MAX_LEAD_S`; 0 builds it at its time, and it leaves
        late by the encoding).
    spin_s : float
        The last stretch before a frame's time waited out by polling the clock, s
        (0 to 2 ms; 0 sleeps to the deadline).
    realtime : bool
        Raise the loop's thread (only it) as far as the system permits, silently (default
        True): SCHED_FIFO at :data:`DEFAULT_RT_PRIORITY` (Linux, root or CAP_SYS_NICE),
        else niceness :data:`DEFAULT_NICE`, else nothing
        (:func:`gtrac_id.twin.bus.raise_thread_priority`); ``stats()['priority']`` says
        what it got.  False leaves it at the caller's.
    realtime_priority : int, optional
        Run the loop's thread (only it) under the real-time FIFO scheduler at this
        priority (1..99; Linux, with root or CAP_SYS_NICE), as ``chrt -f`` does for a
        whole process: other processes then cannot delay its deadlines.  Not permitted,
        the loop ends at once and :meth:`stop` raises a one-line UsageError (where
        ``realtime`` falls back silently).
    engine : EngineMap, optional
        The engine (default: the parameters file's identified one, else the built-in).
    """

    thread_name = "gtrac-id twin"

    def __init__(self, bus: can.BusABC, params=None, *, model: str | None = None, transmission: str | None = None,
                 rate_hz: float = 1000.0, seed: int | None = None, noise=False, origin=None,
                 stop_decel_mps2: float = 1.5, send_timeout_s: float = 0.005, lead_s: float = DEFAULT_LEAD_S,
                 spin_s: float = DEFAULT_SPIN_S, realtime_priority: int | None = None, realtime: bool = True,
                 engine=None) -> None:
        super().__init__(bus)
        if not 1.0 <= float(rate_hz) <= 100_000.0:
            raise UsageError(f"rate {rate_hz} Hz: the model step rate must be within 1..100000 Hz")
        if not 0.0 <= float(lead_s) <= MAX_LEAD_S:
            raise UsageError(f"lead {lead_s} s: must be within 0..{MAX_LEAD_S} s")
        if not 0.0 <= float(spin_s) <= _MAX_SPIN_S:
            raise UsageError(f"spin {spin_s} s: must be within 0..{_MAX_SPIN_S} s")
        if realtime_priority is not None and not 1 <= int(realtime_priority) <= 99:
            raise UsageError(f"real-time priority {realtime_priority}: must be within 1..99")
        if isinstance(params, (str, os.PathLike)):
            params = load_params(Path(params))
        if engine is None and isinstance(params, ParamsFile):
            engine = params.engine  # an engine identified from logs, if the file has one
        p, model, transmission = resolve_params(params, model, transmission)
        if noise is True:
            noise = ChannelNoise()
        self.node = TwinNode(p, model=model, transmission=transmission, dt_s=1.0 / float(rate_hz),
                             noise=noise or None, seed=seed, origin=origin, stop_decel_mps2=stop_decel_mps2,
                             engine=engine)
        self.model = model
        self.send_timeout_s = float(send_timeout_s)
        self.lead_s = float(lead_s)
        self.spin_s = float(spin_s)
        self.realtime_priority = None if realtime_priority is None else int(realtime_priority)
        self.realtime = bool(realtime)
        self.priority: str | None = None  # what the loop's thread got (stats()['priority'])
        self.frames_sent = 0
        self.frames_received = 0
        self.error_frames = 0
        self._lateness: deque[float] = deque(maxlen=200_000)
        self._busy_s = 0.0
        self.forced_rests = 0  # RT_BUDGET_S used up under SCHED_FIFO (stats()['forced_rests'])
        self._lock = threading.Lock()  # the node is read by stats() from other threads

    # ------------------------------------------------------------------ the loop

    def _send(self, frame: Frame) -> None:
        if self._send_frame(frame):
            self.frames_sent += 1
            self._lateness.append(self.now() - frame.time_s)

    def _take(self, msg: can.Message, clock: BusClock) -> None:
        self.frames_received += 1
        if msg.is_error_frame:
            self.error_frames += 1
            return
        if msg.is_remote_frame or len(msg.data) > 8:
            return
        now = self.now()
        self.node.handle(clock.to_run(msg.timestamp, now), now, msg.arbitration_id, bytes(msg.data),
                         msg.is_extended_id)

    def _set_priority(self) -> None:
        p = self.realtime_priority
        try:  # thread 0: the calling thread, the loop's
            os.sched_setscheduler(0, fifo_policy(), os.sched_param(p))
            self.priority = f"SCHED_FIFO {p}"
        except (OSError, AttributeError) as exc:
            raise UsageError(f"real-time priority {p}: {one_line(exc)} (it needs Linux and root or CAP_SYS_NICE)") \
                from None

    def _run(self) -> None:
        if self.realtime_priority is not None:
            self._set_priority()
        elif self.realtime:
            self.priority = raise_thread_priority(DEFAULT_RT_PRIORITY, DEFAULT_NICE)
        node = self.node
        node.start_epoch_s = self.epoch_s
        clock = BusClock()
        lead, spin = self.lead_s, self.spin_s
        held: deque[can.Message] = deque()  # received while a deadline was near
        fifo = (self.priority or "").startswith("SCHED_FIFO")
        rested = time.monotonic()
        with self._lock:
            node.start(0.0)
        while not self._stopping.is_set():
            if fifo and time.monotonic() - rested > RT_BUDGET_S:
                time.sleep(RT_REST_S)
                self.forced_rests += 1
                rested = time.monotonic()
            now = self.now()
            t_frame = node.next_frame()
            if t_frame <= now + spin:
                # the deadline: the frames are built, only sending is left; the last stretch polled
                while self.now() < t_frame:
                    pass
                t0 = time.perf_counter()
                with self._lock:
                    due = node.take_due(self.now())
                for frame in due:
                    self._send(frame)
                self._busy_s += time.perf_counter() - t0
                continue
            free = t_frame - now > GUARD_S  # time for other work before the next frame
            if free and held:
                with self._lock:
                    self._take(held.popleft(), clock)
                continue
            t_build = node.next_build() - lead
            if free and t_build <= now:
                t0 = time.perf_counter()
                with self._lock:
                    node.prepare(now, lead, limit=1)  # then the deadlines are looked at again
                self._busy_s += time.perf_counter() - t0
                continue
            # wait for the next frame (less the polled stretch) or build, woken by the bus
            t_wait = time.monotonic()
            msg = self._sleep_recv(min(t_frame - spin, t_build) if free else t_frame - spin)
            if time.monotonic() - t_wait >= _BLOCKED_S:
                rested = time.monotonic()
            while msg is not None:
                held.append(msg)
                if len(held) >= _MAX_DRAIN:
                    break
                msg = self._sleep_recv(0.0)

    # ------------------------------------------------------------------ figures

    def stats(self) -> dict:
        """What the twin did so far: the node's counts (:meth:`TwinNode.stats`), frames
        sent and received, send failures, the send lateness (s after each frame's
        scheduled time: ``lateness_p50_s``, ``lateness_p99_s``, ``lateness_max_s``), the
        fraction of the run spent building and sending (``busy_fraction``, without the
        polled stretch), the ``lead_s`` and ``spin_s`` it runs with, ``priority``: what
        the loop's thread got (``'SCHED_FIFO 10'``, ``'nice -10'`` or None), and
        ``forced_rests``: how often it ran :data:`RT_BUDGET_S` under SCHED_FIFO without
        blocking and slept :data:`RT_REST_S` so as not to take its core from every
        other process."""
        with self._lock:
            out = self.node.stats()
            late = np.array(self._lateness) if self._lateness else np.zeros(1)
        run_s = 0.0 if math.isnan(self.monotonic0) else self.now()
        out.update(
            run_s=run_s,
            frames_sent=self.frames_sent,
            frames_received=self.frames_received,
            error_frames=self.error_frames,
            tx_errors=self.tx_errors,
            lateness_p50_s=float(np.percentile(late, 50)),
            lateness_p99_s=float(np.percentile(late, 99)),
            lateness_max_s=float(late.max()),
            busy_fraction=self._busy_s / run_s if run_s > 0 else 0.0,
            lead_s=self.lead_s,
            spin_s=self.spin_s,
            realtime_priority=self.realtime_priority,
            realtime=self.realtime,
            priority=self.priority,
            forced_rests=self.forced_rests,
        )
        return out

    @property
    def steer_state(self) -> int:
        """The SteerState the twin reports now (0 manual, 1 automatic active, 2 fault)."""
        return self.node.gate.steer_state
