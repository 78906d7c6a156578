"""The automation computer's commands as the tractor takes them: validation and watchdog.

:class:`CommandGate` is clock-free (it is told the time of every event) and implements
the bus's safety rules (docs/twin.md):

- **Source.**  Commands count only from the address that the automation computer's
  NAME (function 130, industry group 2) holds, as the bus's Address Claimed frames say
  (a :class:`gtrac_id.can.nodes.NodeTable`); while no such NAME has claimed, from 0x80,
  unless another NAME holds 0x80.  With several automation-computer NAMEs on the bus,
  the one with the lowest NAME (J1939 priority) commands.
- **Checksum, length, values.**  A GTRAC_SteerCommand or GTRAC_SpeedCommand shorter
  than 8 bytes, with a wrong checksum, an axle angle beyond +-90 deg or 'not available',
  or a TargetSpeed / Direction that is not available or in error, is ignored.
- **Counter.**  A command counts only if its Counter advances past the last accepted
  command's of the same message by 1..7 (modulo 16: the forward half of the circle, so
  up to six lost frames in a row are tolerated while a repeated, frozen or stepped-back
  counter is not).  After a timeout of that message (and at start) the first command
  only sets the reference counter: it takes two advancing commands to steer again, so a
  frozen counter never steers.
- **Time.**  A command takes effect at its bus timestamp (or at its reception, if the
  timestamp says later); one older than the watchdog when it is received is ignored.
- **Watchdog.**  Once automatic mode has been active (valid steering and speed commands
  both arriving), a gap of 200 ms in either (:data:`WATCHDOG_S`, counted from the last
  valid command's time) latches the fault: SteerState 2, the axles held where they are
  and the speed setpoint ramped to standstill (``stop_decel_mps2``).  The fault clears
  when valid commands of both messages arrive again with CommandStatus 1 (intended to
  steer).  The watchdog fires :data:`WATCHDOG_MARGIN_S` early, so that the fault shows
  on AxleSteerStatus within 200 ms plus one period of the last valid command even when
  a status frame leaves a little late.  The gate is clock-free: it decides at the times
  it is told.  A twin that builds its messages ahead (:meth:`gtrac_id.twin.node.TwinNode.
  prepare`) tells it times up to its lead (at most 2 ms) ahead of the clock, so the
  watchdog then decides on the commands received up to 2 ms before the expiry: it
  never fires later, and a command that arrives in those last 2 ms may come too late
  to prevent the stop (the error is on the side of stopping).  Likewise a command whose
  time the gate has passed takes effect at the next update.
- **Guidance System Command** (ISO 11783-7 PGN 44288) steers instead of
  GTRAC_SteerCommand only while the automation computer has sent no GTRAC_SteerCommand
  at all (valid or not): then the front axle follows ``atan(curvature * wheelbase)``
  with the rear axle straight (SteerMode 0), each command valid for
  :data:`CURVATURE_TIMEOUT_S` (it comes every 100 ms).  Once a GTRAC_SteerCommand has
  been seen, 44288 is ignored for the rest of the run.

CommandStatus 0 (not intended to steer) with otherwise valid commands is manual mode:
SteerState 0, the axles held, the speed command followed.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass

import numpy as np

from gtrac_id.can import j1939
from gtrac_id.can.dbc import Database
from gtrac_id.can.decode import decode_message
from gtrac_id.can.health import gtrac_checksum
from gtrac_id.can.nodes import NodeTable

__all__ = [
    "WATCHDOG_S",
    "WATCHDOG_MARGIN_S",
    "CURVATURE_TIMEOUT_S",
    "MAX_COUNTER_STEP",
    "AUTOMATION_FUNCTION",
    "COMMAND_PGNS",
    "Control",
    "CommandGate",
]

#: No valid command for this long (s) stops the tractor (the watchdog, docs/twin.md).
WATCHDOG_S = 0.200
#: The watchdog fires this much (s) early, for a status frame that leaves late.
WATCHDOG_MARGIN_S = 0.002
#: A Guidance System Command (every 100 ms) stays valid this long, s.
CURVATURE_TIMEOUT_S = 0.300
#: The largest forward step of a command's Counter that counts (modulo 16).
MAX_COUNTER_STEP = 7
#: J1939 function of the automation computer's NAME (industry group 2).
AUTOMATION_FUNCTION = 130
AUTOMATION_DEFAULT_ADDRESS = 0x80

STEER, SPEED, CURVATURE = 65297, 65298, 44288
COMMAND_PGNS = frozenset({STEER, SPEED, CURVATURE})
_ANGLE_LIMIT_DEG = 90.0


@dataclass(frozen=True)
class _Accepted:
    time_s: float
    pgn: int
    values: dict


@dataclass(frozen=True)
class Control:
    """The model's input at one step: axle angle setpoints (deg) and speed setpoint (m/s)."""

    front_deg: float
    rear_deg: float
    speed_mps: float


class CommandGate:
    """Validation, selection and watchdog of the incoming commands (module docstring).

    Parameters
    ----------
    database : Database
        The project DBC (for the command layouts).
    wheelbase_m : float
        For the curvature command, m.
    claims : NodeTable, optional
        The bus's address claims (default: a table of its own, fed by :meth:`observe_claim`).
    stop_decel_mps2 : float
        Deceleration of the speed setpoint to standstill after the watchdog, m/s^2.
    """

    def __init__(self, database: Database, wheelbase_m: float, claims: NodeTable | None = None,
                 stop_decel_mps2: float = 1.5) -> None:
        self.layouts = {p: database[p] for p in COMMAND_PGNS}
        self.wheelbase_m = float(wheelbase_m)
        self.claims = NodeTable() if claims is None else claims
        self._source: int | None | bool = False  # False: to be looked up
        self.stop_decel_mps2 = float(stop_decel_mps2)
        self.rejected: Counter = Counter()
        self.accepted: Counter = Counter()
        self.events: list[tuple[float, str]] = []  # (time_s, 'active' | 'fault' | 'manual' | 'cleared')
        self.axle_mode = False
        self._pending: deque[_Accepted] = deque()
        self._last_accept_t: dict[int, float] = {}  # by PGN, at reception
        self._last_counter: dict[int, int] = {}
        self._synced: dict[int, bool] = {STEER: False, SPEED: False}
        # applied state (advanced by update())
        self._t = -math.inf
        self._valid_t: dict[int, float] = {}
        self._steer: dict | None = None
        self._speed: dict | None = None
        self._curv: dict | None = None
        self.armed = False
        self.fault = False
        self.fault_time_s: float | None = None
        self._state = 0
        # speed controller (limit_acceleration's rule, at the command times)
        self._setpoint = 0.0
        self._setpoint_t: float | None = None
        self._hold: tuple[float, float] | None = None

    # --------------------------------------------------------------- source

    def observe_claim(self, time_s: float, source: int, name: int) -> None:
        """An Address Claimed frame heard on the bus (when ``claims`` is shared, the owner
        feeds the table and calls :meth:`claims_changed` instead)."""
        self.claims.update([time_s], [source], [list(int(name).to_bytes(8, "little"))])
        self.claims_changed()

    def claims_changed(self) -> None:
        """The claims table has taken a claim: look the command source up again."""
        self._source = False

    def command_source(self) -> int | None:
        """The address commands are taken from now, or None (no automation computer holds one)."""
        if self._source is False:
            self._source = self._lookup_source()
        return self._source

    def _lookup_source(self) -> int | None:
        best: tuple[int, int] | None = None
        seen_ac = False
        for rec in self.claims.to_records():
            if rec["function"] == AUTOMATION_FUNCTION and rec["industry_group"] == 2:
                seen_ac = True
                if rec["holds"] and not rec["cannot_claim"]:
                    name = int(rec["name"], 16)
                    if best is None or name < best[0]:
                        best = (name, rec["address"])
        if best is not None:
            return best[1]
        if seen_ac or self.claims.owner(AUTOMATION_DEFAULT_ADDRESS) is not None:
            return None
        return AUTOMATION_DEFAULT_ADDRESS

    # --------------------------------------------------------------- reception

    def _reject(self, reason: str) -> str:
        self.rejected[reason] += 1
        return reason

    def receive(self, time_s: float, received_s: float, can_id: int, data: bytes) -> str:
        """Validate one command frame; returns ``'accepted'`` or why it was ignored.

        ``time_s`` is the frame's bus timestamp and ``received_s`` when it was taken
        off the bus, on the same clock (s).
        """
        _prio, pgn, _dest, source = j1939.split_id(int(can_id))
        if pgn not in COMMAND_PGNS:
            return "not a command"
        t = min(float(time_s), float(received_s))
        if source != self.command_source():
            return self._reject("source")
        if pgn == STEER:
            self.axle_mode = True
        if pgn == CURVATURE and self.axle_mode:
            return self._reject("curvature while axle commands")
        if len(data) < 8:
            return self._reject("length")
        if received_s - t > WATCHDOG_S:
            return self._reject("stale")
        row = np.frombuffer(bytes(data[:8]), np.uint8).reshape(1, 8)
        if pgn in (STEER, SPEED):
            if int(gtrac_checksum(row)[0]) != row[0, 7] >> 4:
                return self._reject("checksum")
        v = {k: float(a[0]) for k, a in decode_message(self.layouts[pgn], row).items()}
        if pgn == STEER:
            f, r = v["FrontAxleAngleCmd"], v["RearAxleAngleCmd"]
            if not (abs(f) < _ANGLE_LIMIT_DEG and abs(r) < _ANGLE_LIMIT_DEG):  # NaN fails too
                return self._reject("value")
        elif pgn == SPEED:
            if not (math.isfinite(v["TargetSpeed"]) and v["Direction"] in (0.0, 1.0)):
                return self._reject("value")
        elif not math.isfinite(v["CurvatureCmd"]):
            return self._reject("value")
        if pgn in (STEER, SPEED):
            counter = int(row[0, 7] & 0x0F)
            last_t = self._last_accept_t.get(pgn)
            if last_t is None or t - last_t > WATCHDOG_S:
                self._synced[pgn] = False
            if not self._synced[pgn]:
                # the first command after a silence only sets the reference counter
                self._synced[pgn] = True
                self._last_counter[pgn] = counter
                self._last_accept_t[pgn] = t
                return self._reject("counter sync")
            step = (counter - self._last_counter[pgn]) % 16
            if not 1 <= step <= MAX_COUNTER_STEP:
                return self._reject("counter")
            self._last_counter[pgn] = counter
        self._last_accept_t[pgn] = t
        if self._pending and t < self._pending[-1].time_s:
            t = self._pending[-1].time_s  # keep the effect times in order
        self._pending.append(_Accepted(t, pgn, v))
        self.accepted[pgn] += 1
        return "accepted"

    # --------------------------------------------------------------- state

    def _steer_source(self) -> int:
        return STEER if self.axle_mode else CURVATURE

    def _timeout(self, pgn: int) -> float:
        return (CURVATURE_TIMEOUT_S if pgn == CURVATURE else WATCHDOG_S) - WATCHDOG_MARGIN_S

    def _expiry(self) -> float:
        """When the freshest steering and speed commands stop being valid (-inf: none)."""
        ts = [self._valid_t.get(p) for p in (self._steer_source(), SPEED)]
        if any(t is None for t in ts):
            return -math.inf
        return min(ts[0] + self._timeout(self._steer_source()), ts[1] + self._timeout(SPEED))

    def _steer_values(self) -> tuple[float, float, int, bool] | None:
        """(front, rear, mode, intended) of the current steering source, or None."""
        if self.axle_mode:
            s = self._steer
            if s is None:
                return None
            mode = s["SteerModeCmd"]
            return (s["FrontAxleAngleCmd"], s["RearAxleAngleCmd"], 15 if math.isnan(mode) else int(mode),
                    s["CommandStatus"] == 1.0)
        c = self._curv
        if c is None:
            return None
        # ISO 11783-7: 1/km positive right; ISO 8855 1/m positive left
        kappa = -c["CurvatureCmd"] / 1000.0
        return math.degrees(math.atan(kappa * self.wheelbase_m)), 0.0, 0, c["CurvatureCmdStatus"] == 1.0

    def _set_state(self, t: float, state: int) -> None:
        if state != self._state:
            self.events.append((t, {0: "manual", 1: "active", 2: "fault"}[state]))
            self._state = state

    def _check(self, t: float) -> None:
        """Latch the watchdog if it expired at or before ``t``; clear the fault if allowed."""
        exp = self._expiry()
        if self.armed and not self.fault and t >= exp:
            self.fault = True
            self.fault_time_s = exp
            self._set_state(exp, 2)
        fresh = t < exp
        sv = self._steer_values()
        if self.fault:
            if fresh and sv is not None and sv[3] and self._valid_t[self._steer_source()] > self.fault_time_s \
                    and self._valid_t[SPEED] > self.fault_time_s:
                self.fault = False
                self.events.append((t, "cleared"))
        if not self.fault:
            if fresh:
                self.armed = True
            self._set_state(t, 1 if fresh and sv is not None and sv[3] else 0)

    def update(self, time_s: float) -> None:
        """Advance to ``time_s``: apply the accepted commands up to then, run the watchdog."""
        t = float(time_s)
        while self._pending and self._pending[0].time_s <= t + 1e-12:
            cmd = self._pending.popleft()
            self._check(cmd.time_s)  # a watchdog expiry before this command
            self._valid_t[cmd.pgn] = cmd.time_s
            if cmd.pgn == STEER:
                self._steer = cmd.values
            elif cmd.pgn == CURVATURE:
                self._curv = cmd.values
            else:
                self._speed = cmd.values
            self._check(cmd.time_s)
            if cmd.pgn == SPEED:
                self._ramp(cmd.time_s, cmd.values)
        self._check(t)
        self._t = max(self._t, t)

    def _ramp(self, t: float, v: dict) -> None:
        """The speed controller's setpoint, as :func:`gtrac_id.model.integrate.limit_acceleration`
        applies it at the command times; it moves only while commands are in control."""
        target = v["TargetSpeed"] * (-1.0 if v["Direction"] == 0.0 else 1.0)
        a = v["MaxAcceleration"]
        t_prev = t if self._setpoint_t is None else self._setpoint_t
        lim = a * max(0.0, t - t_prev) if math.isfinite(a) else math.inf
        if self.active_at(t):
            self._setpoint += min(max(target - self._setpoint, -lim), lim)
        self._setpoint_t = t

    def active_at(self, t: float) -> bool:
        """Whether commands steer and drive at ``t`` (after :meth:`update` to ``t``)."""
        return not self.fault and t < self._expiry()

    @property
    def speed_setpoint_mps(self) -> float:
        """The speed controller's setpoint now, m/s (signed)."""
        return self._setpoint

    @property
    def steer_state(self) -> int:
        """AxleSteerStatus.SteerState now: 0 manual, 1 automatic active, 2 fault."""
        return self._state

    @property
    def steer_mode(self) -> float:
        """AxleSteerStatus.SteerMode: the mode of the last valid steering command (NaN, sent
        as 'not available', before one)."""
        sv = self._steer_values()
        return math.nan if sv is None or sv[2] == 15 else float(sv[2])

    def control(self, time_s: float, dt_s: float, front_actual_deg: float, rear_actual_deg: float) -> Control:
        """The model's input for the step from ``time_s`` (call :meth:`update` first).

        Active and intended to steer: the commanded angles and the ramped speed
        setpoint.  Active, not intended to steer: axles held, speed followed.  Otherwise
        (fault, before the first commands, after a silence): axles held where they are
        and the setpoint ramped to 0 at ``stop_decel_mps2``.
        """
        active = self.active_at(time_s)
        sv = self._steer_values()
        if active and sv is not None and sv[3]:
            self._hold = None
            front, rear = sv[0], sv[1]
        else:
            if self._hold is None:
                self._hold = (float(front_actual_deg), float(rear_actual_deg))
            front, rear = self._hold
        if not active:
            step = self.stop_decel_mps2 * dt_s
            self._setpoint -= min(max(self._setpoint, -step), step)
            self._setpoint_t = time_s + dt_s
        return Control(front, rear, self._setpoint)
