"""The twin's nodes as a clock-free state machine: frames in, the model stepped, frames out.

:class:`TwinNode` is what :class:`gtrac_id.twin.Twin` runs in real time, and what tests
and benchmarks run in virtual time.  It plays the tractor's nodes on the bus
(docs/twin.md; engine 0x00, transmission 0x03, steering 0x13, GNSS 0x1C,
TECU 0xF0): it claims their addresses (:mod:`gtrac_id.twin.claims`), takes the
automation computer's commands through :class:`gtrac_id.twin.commands.CommandGate`,
steps the built-in model (the same ``casadi.Function`` RK4 step that
:func:`gtrac_id.model.integrate` integrates, :func:`gtrac_id.model.integrate.rk4_step`)
on its fixed grid, and sends every status message of
:data:`gtrac_id.can.encode.BUS_SCHEDULE` at its period, encoded exactly as ``gtrac-id
simulate`` encodes it.

Time is the node's run time in seconds (0 at start); the bus's epoch is
``start_epoch_s`` plus run time.  Matching :mod:`gtrac_id.sim.logs`:

- the commands are held from their time on and the step from grid time ``t_k`` takes
  the command in force at ``t_k`` (the zero-order hold of the simulator); the speed
  setpoint is the command ramped by its MaxAcceleration at the command times;
- message ``m`` is sampled at ``MESSAGE_OFFSETS_S[m] + j * period`` (the encoder's
  :func:`~gtrac_id.bus.encode_channels.sample_times`), its channels linearly
  interpolated between the model's grid points as the encoder interpolates the
  simulator's run (GNSS at the antenna, compass angles modulo 360, distances the
  trapezoidal integral of the speeds); then the encoder's public one-sample path,
  :class:`~gtrac_id.bus.encode_channels.MessageEncoder` (the signal conversion,
  counters, checksums, quantisation of :func:`~gtrac_id.bus.encode_channels.encode_run`),
  makes the frames.  The model is one step ahead of the clock so that the next grid
  point exists; its outputs there use the command in force now.
  A multi-frame message (EC1 by BAM, 129029 by fast packet) completes at its sample
  time, as the encoder places it, so its values are extrapolated from the last two grid
  points over the frames' span (6 ms for 129029);
- Address Claimed of every node at time 0, 1 ms apart.

Building ahead (:meth:`TwinNode.prepare`): a real-time loop builds each message up to
``lead_s`` (at most :data:`MAX_LEAD_S`, 2 ms) before it is due and only sends it at its
time, so that the encoding does not delay it.  The node then runs up to the lead ahead
of the clock, with the commands received so far: a command whose bus time the model
has already passed takes effect at the first step not yet taken (so at most the lead
plus one step after its time), and the watchdog decides on the commands received up to
the lead before its expiry (it fires no later, and at most the lead earlier; module
:mod:`gtrac_id.twin.commands`).  A message already built is withdrawn, never sent, when
its node loses or changes its address before the message is due.  Without ``prepare``
(virtual time, :meth:`TwinNode.advance` alone) nothing runs ahead.

Where the live node differs from the offline log, on purpose: SteerState is what the
command gate says (0 before the automation computer's commands arrive, 2 after the
watchdog); SteerMode is the last valid command's; the TECU (0xF0, a self-configurable
address) starts sending 250 ms after its claim (J1939-81); a slot that the real-time
loop reaches more than one period late is skipped (its counter still advances, so a
receiver sees the loss).
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from gtrac_id.bus.encode_channels import (
    DEFAULT_ENGINE_CONFIG,
    DEFAULT_START_S,
    MESSAGE_OFFSETS_S,
    ChannelNoise,
    ChannelRun,
    MessageEncoder,
    default_node_names,
)
from gtrac_id.can import j1939
from gtrac_id.can.dbc import Database, load_database
from gtrac_id.can.encode import BUS_SCHEDULE
from gtrac_id.model import Params, initial_state, model_function, rk4_step, state_names
from gtrac_id.model.powertrain import ENGINE_REFERENCE_TORQUE_NM, GEAR_RATIOS, gear_of_ratio
from gtrac_id.model.vehicle import OUTPUT_NAMES, level_of
from gtrac_id.sim.logs import DEFAULT_ORIGIN, model_options
from gtrac_id.twin.claims import AddressClaimer, Frame
from gtrac_id.twin.commands import COMMAND_PGNS, CommandGate

__all__ = ["NODE_KEYS", "TWIN_PGNS", "MAX_LEAD_S", "TwinNode"]

#: The most a message may be built ahead of its time, s (:meth:`TwinNode.prepare`): the
#: bound of the extra delay of a command and of the watchdog's early decision.
MAX_LEAD_S = 0.002

#: The tractor's nodes the twin plays, by preferred address.
NODE_KEYS: dict[int, str] = {0x00: "engine", 0x03: "transmission", 0x13: "steering", 0x1C: "gnss", 0xF0: "tecu"}
#: The messages the twin sends: every message of the bus not sent by the automation computer.
TWIN_PGNS: tuple[int, ...] = tuple(p for p, s in BUS_SCHEDULE.items() if s.source_address in NODE_KEYS)

_MODEL_CHANNELS = (
    "front_axle_angle_deg", "rear_axle_angle_deg", "yaw_rate_dps", "ground_speed_mps", "wheel_speed_mps",
    "engine_speed_rpm", "engine_torque_pct", "drive_speed_ratio", "front_wheel_speed_radps",
    "rear_wheel_speed_radps", "heading_deg", "course_deg", "sog_mps", "ax_mps2", "ay_mps2", "curvature_per_m",
)
_DISTANCES = ("wheel_speed_mps", "ground_speed_mps")
#: Messages whose status fields come from the command gate.
_STATUS_PGNS = frozenset({65296, 44032})


@dataclass
class _Slot:
    pgn: int
    node: str
    period_s: float
    offset_s: float
    span_s: float
    index: int = 0

    def __post_init__(self) -> None:
        self._set()

    def _set(self) -> None:
        # as encode_channels.sample_times: rounded to the microsecond
        self.sample_s = round(self.offset_s + self.period_s * self.index, 6)
        self.trigger_s = self.sample_s - self.span_s

    def sample_time(self) -> float:
        return self.sample_s

    def trigger_time(self) -> float:
        return self.trigger_s

    def next(self) -> None:
        self.index += 1
        self._set()


class TwinNode:
    """The tractor's nodes: see the module docstring.

    Parameters
    ----------
    params : gtrac_id.model.Params, optional
        Default: the model's defaults.
    model : {'kinematic', 'dynamic-linear', 'dynamic-lugre'}
    transmission : {'cvt', 'stepped'}
    dt_s : float
        Model step, s (``1 / --rate-hz``).
    noise : ChannelNoise, optional
        Sensor noise added before quantisation (None: clean).
    seed : int, optional
        Seed of the noise.
    origin : LocalFrame, optional
        Where the tractor starts (default :data:`gtrac_id.sim.logs.DEFAULT_ORIGIN`).
    start_epoch_s : float
        Epoch time of run time 0 (129029 date and time).
    names : mapping of int to int, optional
        NAMEs of the nodes by preferred address (default the bus's,
        :func:`~gtrac_id.bus.encode_channels.default_node_names`).
    database : Database, optional
    stop_decel_mps2 : float
        Deceleration of the controlled stop after the watchdog, m/s^2.
    engine : EngineMap, optional
        The engine (default the built-in one; a parameters file's identified engine).
    """

    def __init__(
        self,
        params=None,
        *,
        model: str = "dynamic-linear",
        transmission: str = "cvt",
        dt_s: float = 0.001,
        noise: ChannelNoise | None = None,
        seed: int | None = None,
        origin=None,
        start_epoch_s: float = DEFAULT_START_S,
        names: Mapping[int, int] | None = None,
        database: Database | None = None,
        stop_decel_mps2: float = 1.5,
        engine=None,
    ) -> None:
        if not dt_s > 0:
            raise ValueError(f"model step {dt_s} must be > 0")
        self.params = params or Params()
        self.level = level_of(model)
        self.transmission = transmission
        self.dt_s = float(dt_s)
        self.noise = noise
        self.origin = DEFAULT_ORIGIN if origin is None else origin
        self.start_epoch_s = float(start_epoch_s)
        self.db = database or load_database()
        self._init_model(model_options(transmission, engine))
        self._init_nodes(names, stop_decel_mps2)
        self._init_messages(noise, seed)
        self.started = False
        self.sent: dict[int, int] = {}
        self.skipped: dict[int, int] = {}
        self.withdrawn: dict[int, int] = {}
        self._warm_up()

    def _init_model(self, options) -> None:
        """The model's RK4 step and output function, their CasADi buffers, the grid."""
        # the same RK4 step the simulator integrates, evaluated through CasADi's buffers
        self._step_fn = rk4_step(self.level, self.dt_s, options)
        self._out_fn = model_function(self.level, options)
        x0 = initial_state(self.level, self.params, engine=options.engine)
        self._nx, self._ny = x0.size, len(OUTPUT_NAMES)
        self._x = np.array(x0, dtype=float)
        self._u = np.zeros(3)
        self._p = np.ascontiguousarray(self.params.to_vector(), dtype=float)
        self._x_next = np.empty(self._nx)
        self._y = np.empty(self._ny)
        self._y_pred = np.empty(self._ny)
        self._xdot = np.empty(self._nx)
        self._step_eval = self._bind(self._step_fn, (self._x, self._u, self._p), (self._x_next, self._y))
        self._out_eval = self._bind(self._out_fn, (self._x, self._u, self._p), (self._xdot, self._y_pred))
        self._iy = {n: i for i, n in enumerate(OUTPUT_NAMES)}
        sn = state_names(self.level)
        self._i_front, self._i_rear = sn.index("front_axle_angle_rad"), sn.index("rear_axle_angle_rad")
        # grid: self._x is the state at t_k = k * dt; _y_last is y at t_{k-1}
        self.k = 0
        self._y_last: np.ndarray | None = None
        self._dist_last = {n: 0.0 for n in _DISTANCES}
        self._pred_valid = False
        self.steps = 0

    def _init_nodes(self, names: Mapping[int, int] | None, stop_decel_mps2: float) -> None:
        """The address claimer of the nodes and the command gate."""
        names = default_node_names() if names is None else dict(names)
        self.claimer = AddressClaimer({NODE_KEYS[a]: (a, names[a]) for a in NODE_KEYS})
        self.gate = CommandGate(self.db, self.params.wheelbase_m, claims=self.claimer.others,
                                stop_decel_mps2=stop_decel_mps2)

    def _init_messages(self, noise: ChannelNoise | None, seed: int | None) -> None:
        """Per message: its noise generator, its encoder and its slot; the send queue."""
        entropy = np.random.SeedSequence(seed).entropy
        self._rng = {p: np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=(p, 0))) for p in TWIN_PGNS}
        self._encoders = {p: MessageEncoder(self.db, p, origin=self.origin, noise=noise,
                                            engine_config=DEFAULT_ENGINE_CONFIG) for p in TWIN_PGNS}
        self._slots = [
            _Slot(p, NODE_KEYS[BUS_SCHEDULE[p].source_address], BUS_SCHEDULE[p].period_s, MESSAGE_OFFSETS_S[p],
                  self._encoders[p].span_s)
            for p in TWIN_PGNS
        ]
        # (time, order, frame, owner): owner (node, pgn, message number) of a status frame,
        # None for claims and answers, which are never withdrawn
        self._queue: list[tuple[float, int, Frame, tuple | None]] = []
        self._seq = itertools.count()

    @staticmethod
    def _bind(fn, args, results):
        buf, evaluate = fn.buffer()
        for i, a in enumerate(args):
            buf.set_arg(i, memoryview(a))
        for i, r in enumerate(results):
            buf.set_res(i, memoryview(r))
        return buf, evaluate

    def _warm_up(self) -> None:
        """Run every code path once (imports, caches), so the first real slot is not late."""
        self._out_eval[1]()
        for slot in self._slots:
            self._encode(slot, warm=True)

    # ------------------------------------------------------------------ the model

    def _advance_model(self, t: float) -> None:
        """Step until ``t_{k-1} <= t < t_k`` (the state one step ahead of ``t``)."""
        while self.k * self.dt_s <= t + 1e-9 or self._y_last is None:
            tk = self.k * self.dt_s
            self.gate.update(tk)
            ctrl = self.gate.control(tk, self.dt_s, math.degrees(self._x[self._i_front]),
                                     math.degrees(self._x[self._i_rear]))
            self._u[:] = (ctrl.front_deg, ctrl.rear_deg, ctrl.speed_mps)
            self._step_eval[1]()
            y = self._y.copy()
            if self._y_last is not None:
                for n in _DISTANCES:
                    i = self._iy[n]
                    self._dist_last[n] += 0.5 * (abs(self._y_last[i]) + abs(y[i])) * self.dt_s
            self._y_last = y
            self._x[:] = self._x_next
            self.k += 1
            self.steps += 1
            self._pred_valid = False

    def _window(self, s: float) -> ChannelRun:
        """The run around sample time ``s``: grid points t_{k-1}, t_k (predicted), and ``s``
        itself, linearly extrapolated, when it lies beyond t_k."""
        if not self._pred_valid:
            self._out_eval[1]()
            self._pred_valid = True
        y0, y1 = self._y_last, self._y_pred
        t0, t1 = (self.k - 1) * self.dt_s, self.k * self.dt_s
        times = [t0, t1]
        rows = [y0, y1]
        dist = {}
        for n in _DISTANCES:
            i = self._iy[n]
            d0 = self._dist_last[n]
            dist[n] = [d0, d0 + 0.5 * (abs(y0[i]) + abs(y1[i])) * self.dt_s]
        if s > t1 + 1e-9:
            w = (s - t0) / self.dt_s
            rows.append(y0 + w * (y1 - y0))
            times.append(s)
            for n in _DISTANCES:
                dist[n].append(dist[n][0] + w * (dist[n][1] - dist[n][0]))
        ys = np.array(rows)
        cols = {"time_s": np.array(times)}
        for n in _MODEL_CHANNELS:
            cols[n] = ys[:, self._iy[n]]
        cols["x_m"] = ys[:, self._iy["antenna_x_m"]]
        cols["y_m"] = ys[:, self._iy["antenna_y_m"]]
        m = len(times)
        cols["engine_reference_torque_nm"] = np.full(m, ENGINE_REFERENCE_TORQUE_NM)
        cols["steer_state"] = np.full(m, float(self.gate.steer_state))
        cols["steer_mode"] = np.full(m, self.gate.steer_mode)
        if self.transmission == "stepped":
            cols["current_gear"] = np.asarray(gear_of_ratio(cols["drive_speed_ratio"], GEAR_RATIOS), np.float64)
        # only columns the encoder reads, float arrays of one length: no checks needed
        return ChannelRun.from_columns(cols.pop("time_s"), cols, {n: np.array(v) for n, v in dist.items()})

    # ------------------------------------------------------------------ messages

    def _encode(self, slot: _Slot, warm: bool = False) -> list[Frame]:
        """The frames of ``slot``'s current sample (times in run time)."""
        pgn = slot.pgn
        s = slot.sample_time()
        if warm:
            s = 0.0 + slot.span_s
            zeros = np.zeros(2)
            run = ChannelRun.from_columns(np.array([0.0, self.dt_s]),
                                          {**{n: zeros for n in _MODEL_CHANNELS}, "x_m": zeros, "y_m": zeros,
                                           "engine_reference_torque_nm": np.ones(2)},
                                          {n: zeros for n in _DISTANCES})
            rng = np.random.default_rng(0)
        else:
            self._advance_model(slot.trigger_time())
            if pgn in _STATUS_PGNS:
                self.gate.update(s)
            run = self._window(s)
            rng = self._rng[pgn]
        address = self.claimer.address(slot.node)
        frames = self._encoders[pgn].encode(run, s, index=slot.index, start_s=self.start_epoch_s, rng=rng,
                                            source_address=address)
        return [Frame(t, i, d) for t, i, d in frames]

    def _push(self, frames: list[Frame], owner: tuple | None = None) -> None:
        for f in frames:
            heapq.heappush(self._queue, (f.time_s, next(self._seq), f, owner))

    def _build(self, now_s: float, until_s: float, limit: int | None = None) -> None:
        """Encode and queue every slot (at most ``limit``) whose first frame is due by
        ``until_s``; at ``now_s``, a slot more than one period late, or of a node that may
        not send, is skipped."""
        built = 0
        while limit is None or built < limit:
            slot = min(self._slots, key=lambda s: s.trigger_s)
            trig = slot.trigger_s
            if trig > until_s + 1e-9:
                break
            if now_s - trig > slot.period_s or not self.claimer.may_send(slot.node, trig):
                self.skipped[slot.pgn] = self.skipped.get(slot.pgn, 0) + 1
            else:
                frames = self._encode(slot)
                self.sent[slot.pgn] = self.sent.get(slot.pgn, 0) + 1
                self._push(frames, (slot.node, slot.pgn, slot.index))
                built += 1
            slot.next()

    def _withdraw(self) -> None:
        """Drop the queued frames of nodes that no longer hold the address they carry (or
        may not send then): a node that lost its address falls silent on it at once."""
        keep, gone = [], set()
        for item in self._queue:
            owner = item[3]
            if owner is not None and (self.claimer.address(owner[0]) != item[2].can_id & 0xFF
                                      or not self.claimer.may_send(owner[0], item[0])):
                gone.add(owner)
            else:
                keep.append(item)
        if gone:
            heapq.heapify(keep)
            self._queue = keep
            for _node, pgn, _index in gone:
                self.withdrawn[pgn] = self.withdrawn.get(pgn, 0) + 1
                self.sent[pgn] -= 1

    # ------------------------------------------------------------------ the interface

    def start(self, time_s: float = 0.0) -> None:
        """Claim the nodes' addresses (the first frames :meth:`advance` returns)."""
        self.started = True
        self._push(self.claimer.start(time_s))

    def handle(self, time_s: float, received_s: float, can_id: int, data: bytes, extended: bool = True) -> str | None:
        """Take one received data frame: ``time_s`` its bus timestamp, ``received_s`` now
        (run time, s).  Returns the command verdict for commands, else None."""
        if not extended:
            return None
        pgn = j1939.pgn_of(int(can_id))
        if pgn in COMMAND_PGNS:
            return self.gate.receive(time_s, received_s, can_id, data)
        self._push(self.claimer.handle(received_s, can_id, data))
        if pgn == j1939.PGN_ADDRESS_CLAIMED:
            self.gate.claims_changed()  # the gate reads the claimer's table
            if self._queue:
                self._withdraw()
        return None

    def next_due(self) -> float:
        """Run time of the next frame to send or slot to encode, s."""
        return min(self.next_build(), self.next_frame())

    def next_build(self) -> float:
        """Run time at which the next slot not yet built has its first frame due, s."""
        return min(s.trigger_s for s in self._slots)

    def next_frame(self) -> float:
        """Run time of the next frame already built (queued), s; inf when none."""
        return self._queue[0][0] if self._queue else math.inf

    def advance(self, time_s: float) -> list[Frame]:
        """Every frame due at or before ``time_s``, in time order (each with its own time).

        Slots due by then that :meth:`prepare` has not built are built now.  A slot
        reached more than one period late is skipped, as is a slot of a node that may
        not send (no address, or within 250 ms of claiming 128..247).
        """
        t = float(time_s)
        self._build(t, t)
        out: list[Frame] = []
        while self._queue and self._queue[0][0] <= t + 1e-9:
            out.append(heapq.heappop(self._queue)[2])
        self._advance_model(t)
        return out

    def take_due(self, time_s: float) -> list[Frame]:
        """The frames already built (queued) that are due at or before ``time_s``, in time
        order, and nothing else: a real-time loop's deadline does only this and sends."""
        t = float(time_s) + 1e-9
        out: list[Frame] = []
        while self._queue and self._queue[0][0] <= t:
            out.append(heapq.heappop(self._queue)[2])
        return out

    def prepare(self, time_s: float, lead_s: float, limit: int | None = None) -> None:
        """At run time ``time_s``, build every message (at most ``limit``) whose first
        frame is due within ``lead_s`` (0..:data:`MAX_LEAD_S`), for :meth:`take_due` or
        :meth:`advance` to hand out at its time.

        The model and the command gate are taken up to the last built message's time
        (see the module docstring for what that means for late commands).  A message
        more than one period late is skipped, as in :meth:`advance`."""
        if not 0.0 <= lead_s <= MAX_LEAD_S + 1e-12:
            raise ValueError(f"lead {lead_s} s must be within 0..{MAX_LEAD_S} s")
        t = float(time_s)
        self._build(t, t + lead_s, limit)

    def stats(self) -> dict:
        """Counts so far: messages sent, skipped and withdrawn (built, then not or not
        completely sent: the node lost its address) per PGN, commands accepted and rejected
        by reason, the gate's events (time, 'active' | 'manual' | 'fault' | 'cleared'),
        claim contests, model steps."""
        return {
            "messages_sent": dict(self.sent),
            "slots_skipped": dict(self.skipped),
            "messages_withdrawn": dict(self.withdrawn),
            "commands_accepted": {str(k): v for k, v in self.gate.accepted.items()},
            "commands_rejected": dict(self.gate.rejected),
            "events": list(self.gate.events),
            "contests": list(self.claimer.contests),
            "model_steps": self.steps,
        }
