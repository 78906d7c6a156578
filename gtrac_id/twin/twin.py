"""``Twin(bus, params)``: the built-in model as the tractor's nodes on a live python-can bus.

    import can
    from gtrac_id.twin import Twin

    bus = can.Bus(interface="virtual", channel="test")
    with Twin(bus, "params.json") as twin:     # start(): claims within a millisecond
        ...                                    # drive it as the automation computer would
    # stop(): the loop ends, the bus stays open (it is the caller's)

The loop runs :class:`gtrac_id.twin.node.TwinNode` in real time in a background thread:
it waits for the next frame's deadline (computed from the start on the monotonic clock,
never by adding up sleeps) in ``bus.recv(timeout)``, so a frame that arrives wakes it at
once; it hands every received frame to the node with its bus timestamp, and sends what
the node says is due.  Received bus timestamps are mapped onto the run's clock by
:class:`gtrac_id.twin.bus.BusClock`.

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

from gtrac_id.errors import ParamsError
from gtrac_id.twin.bus import BusClock, BusWorker
from gtrac_id.twin.claims import Frame
from gtrac_id.twin.node import TwinNode

__all__ = ["Twin", "TX_FAILURE_LIMIT_S", "resolve_params"]

#: Sending may fail this long (s) before the twin gives up with a BusError.
TX_FAILURE_LIMIT_S = BusWorker.tx_failure_limit_s
_MAX_DRAIN = 64  # frames taken off the bus before the next deadline is looked at


def resolve_params(params, model: str | None = None, transmission: str | None = None):
    """``(Params, model, transmission)`` from a params file path, a ParamsFile, a Params or None.

    ``model`` and ``transmission`` given here win over the file's; the defaults are
    ``dynamic-linear`` and ``cvt``.
    """
    from gtrac_id.model import Params, ParamsFile, load_params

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
    """

    thread_name = "gtrac-id twin"

    def __init__(self, bus: can.BusABC, params=None, *, model: str | None = None, transmission: str | None = None,
                 rate_hz: float = 1000.0, seed: int | None = None, noise=False, origin=None,
                 stop_decel_mps2: float = 1.5, send_timeout_s: float = 0.005) -> None:
        super().__init__(bus)
        from gtrac_id.can.encode_channels import ChannelNoise
        from gtrac_id.errors import UsageError

        if not 1.0 <= float(rate_hz) <= 100_000.0:
            raise UsageError(f"rate {rate_hz} Hz: the model step rate must be within 1..100000 Hz")
        p, model, transmission = resolve_params(params, model, transmission)
        if noise is True:
            noise = ChannelNoise()
        self.node = TwinNode(p, model=model, transmission=transmission, dt_s=1.0 / float(rate_hz),
                             noise=noise or None, seed=seed, origin=origin, stop_decel_mps2=stop_decel_mps2)
        self.model = model
        self.send_timeout_s = float(send_timeout_s)
        self.frames_sent = 0
        self.frames_received = 0
        self.error_frames = 0
        self._lateness: deque[float] = deque(maxlen=200_000)
        self._busy_s = 0.0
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

    def _run(self) -> None:
        node = self.node
        node.start_epoch_s = self.epoch_s
        clock = BusClock()
        node.start(0.0)
        while not self._stopping.is_set():
            msg = self._sleep_recv(node.next_due())
            drained = 0
            while msg is not None:
                with self._lock:
                    self._take(msg, clock)
                drained += 1
                if drained >= _MAX_DRAIN:
                    break
                msg = self._sleep_recv(0.0)
            t0 = time.perf_counter()
            with self._lock:
                due = node.advance(self.now())
            for frame in due:
                self._send(frame)
            self._busy_s += time.perf_counter() - t0

    # ------------------------------------------------------------------ figures

    def stats(self) -> dict:
        """What the twin did so far: the node's counts (:meth:`TwinNode.stats`), frames
        sent and received, send failures, and the send lateness (s after each frame's
        scheduled time: ``lateness_p50_s``, ``lateness_p99_s``, ``lateness_max_s``)."""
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
        )
        return out

    @property
    def steer_state(self) -> int:
        """The SteerState the twin reports now (0 manual, 1 automatic active, 2 fault)."""
        return self.node.gate.steer_state
