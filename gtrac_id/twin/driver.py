"""The scenario driver: a test's command profile played on a live bus as the automation computer.

:func:`command_frames` encodes a scenario's commands exactly as ``gtrac-id simulate``
writes them (:func:`gtrac_id.bus.encode_channels.encode_run` over the simulator's 1 ms
zero-order hold of the 20 ms commands: GTRAC_SteerCommand and GTRAC_SpeedCommand every
20 ms with counters and checksums, the Guidance System Command every 100 ms, at the
encoder's offsets).  :class:`Driver` claims the automation computer's address (0x80,
NAME function 130) and, 250 ms later (J1939-81: 0x80 is a self-configurable address),
sends those frames at their times from the monotonic clock.  It answers Requests for
Address Claimed and defends its address like the twin (:mod:`gtrac_id.twin.claims`);
if it loses the address it moves, and its commands follow it (the tractor takes them
from whatever address the automation computer's NAME holds).

It also watches the tractor's GTRAC_AxleSteerStatus and keeps the times of SteerState
changes (:attr:`Driver.steer_states`), so a harness sees a watchdog fault.
"""

from __future__ import annotations

import dataclasses

import can
import numpy as np

from gtrac_id.bus.encode_channels import default_node_names, encode_run
from gtrac_id.can import j1939
from gtrac_id.can.dbc import Database, load_database
from gtrac_id.can.decode import decode_message
from gtrac_id.can.encode import BUS_SCHEDULE, encode_samples
from gtrac_id.can.frames import FrameChunk
from gtrac_id.errors import BusError
from gtrac_id.model.params import Params
from gtrac_id.model.scenarios import commands, resolve_scenario, steer_mode
from gtrac_id.twin.bus import BusClock, BusWorker
from gtrac_id.twin.claims import CLAIM_HOLD_S, AddressClaimer, Frame

__all__ = ["AUTOMATION_ADDRESS", "COMMAND_MESSAGES", "automation_name", "command_run", "command_frames", "steer_command",
           "speed_command", "Driver"]

AUTOMATION_ADDRESS = 0x80
#: What the automation computer sends (the command messages of docs/twin.md).
COMMAND_MESSAGES = (44288, 65297, 65298)


def automation_name() -> int:
    """The automation computer's NAME on this bus (function 130, industry group 2)."""
    return default_node_names()[AUTOMATION_ADDRESS]


def _hold(t_cmd: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Zero-order hold, as the simulator holds the commands on its grid."""
    i = np.clip(np.searchsorted(t_cmd, t + 1e-9, side="right") - 1, 0, t_cmd.size - 1)
    return values[i]


def command_run(scenario, *, wheelbase_m: float | None = None, dt_s: float = 0.001) -> dict[str, np.ndarray]:
    """The commanded channels of a scenario on the simulator's grid (what
    :func:`gtrac_id.sim.logs.scenario_run` puts beside the model's outputs).

    Returns
    -------
    dict of str to ndarray, each shape (m,)
        ``time_s`` (0 to the scenario's duration by ``dt_s``), the axle angle and speed
        commands, ``curvature_cmd_per_m`` (kinematic, of the wheelbase), and the status
        fields ``steer_mode_cmd``, ``command_status``, ``max_accel_mps2``.
    """
    L = Params().wheelbase_m if wheelbase_m is None else float(wheelbase_m)
    cmd = commands(scenario)
    t_cmd = cmd["time_s"]
    n = int(np.floor(t_cmd[-1] / dt_s + 1e-9))
    t = dt_s * np.arange(n + 1)
    run = {"time_s": t}
    for name in ("front_axle_angle_cmd_deg", "rear_axle_angle_cmd_deg", "speed_cmd_mps", "steer_mode_cmd",
                 "command_status", "max_accel_mps2"):
        run[name] = _hold(t_cmd, np.asarray(cmd[name], np.float64), t)
    front, rear = run["front_axle_angle_cmd_deg"], run["rear_axle_angle_cmd_deg"]
    run["curvature_cmd_per_m"] = (np.tan(np.radians(front)) - np.tan(np.radians(rear))) / L
    return run


def command_frames(scenario, *, database: Database | None = None, wheelbase_m: float | None = None) -> FrameChunk:
    """The automation computer's frames of a scenario, times in s from the scenario's start.

    Exactly the frames of messages 44288, 65297 and 65298 that ``gtrac-id simulate``
    writes for the scenario (same offsets, counters, checksums), without the address
    claims.
    """
    db = database or load_database()
    return encode_run(db, command_run(scenario, wheelbase_m=wheelbase_m), start_s=0.0,
                      messages=COMMAND_MESSAGES, names={})


def _command(pgn: int, counter: int, signals: dict, source: int, database: Database | None) -> can.Message:
    sched = dataclasses.replace(BUS_SCHEDULE[pgn], source_address=int(source))
    chunk = encode_samples(database or load_database(), pgn, np.zeros(1),
                           {k: np.array([float(v)]) for k, v in signals.items()}, schedule=sched,
                           counter_start=int(counter) % 16)
    return can.Message(arbitration_id=int(chunk.can_id[0]), data=bytes(chunk.data[0, :8]), is_extended_id=True)


def steer_command(counter: int, front_deg: float, rear_deg: float = 0.0, *, mode: int | None = None,
                  intended: bool = True, source: int = AUTOMATION_ADDRESS,
                  database: Database | None = None) -> can.Message:
    """One GTRAC_SteerCommand, with its Counter and Checksum, for a harness to send.

    ``mode`` (SteerModeCmd) defaults to what the angles' signs say
    (:func:`gtrac_id.model.scenarios.steer_mode`); ``intended`` is CommandStatus.
    """
    if mode is None:
        mode = int(steer_mode(np.array([front_deg]), np.array([rear_deg]))[0])
    return _command(65297, counter, {"FrontAxleAngleCmd": front_deg, "RearAxleAngleCmd": rear_deg,
                                     "SteerModeCmd": mode, "CommandStatus": 1 if intended else 0}, source, database)


def speed_command(counter: int, speed_mps: float, *, max_accel_mps2: float = float("nan"),
                  source: int = AUTOMATION_ADDRESS, database: Database | None = None) -> can.Message:
    """One GTRAC_SpeedCommand (signed speed: negative is reverse; NaN acceleration: no limit)."""
    return _command(65298, counter, {"TargetSpeed": abs(speed_mps), "Direction": 0 if speed_mps < 0 else 1,
                                     "MaxAcceleration": max_accel_mps2}, source, database)


class Driver(BusWorker):
    """A scenario played on ``bus`` as the automation computer (module docstring).

    Parameters
    ----------
    bus : can.BusABC
        Any python-can bus (the caller keeps it).
    scenario : Scenario or str
        A :class:`gtrac_id.model.scenarios.Scenario`, a built-in name or a scenario file.
    name : int, optional
        The 64-bit NAME to claim with (default :func:`automation_name`).
    address : int
        The preferred address (0x80).
    duration_s : float, optional
        Stop after this many seconds of the scenario (default: all of it).
    wheelbase_m : float, optional
        For the Guidance System Command's curvature (default: the model's default).
    """

    thread_name = "gtrac-id driver"

    def __init__(self, bus: can.BusABC, scenario, *, name: int | None = None, address: int = AUTOMATION_ADDRESS,
                 duration_s: float | None = None, wheelbase_m: float | None = None,
                 database: Database | None = None) -> None:
        super().__init__(bus)
        self.scenario = resolve_scenario(scenario) if isinstance(scenario, str) else scenario
        self.db = database or load_database()
        frames = command_frames(self.scenario, database=self.db, wheelbase_m=wheelbase_m)
        if duration_s is not None:
            frames = frames.select(frames.timestamp_s <= float(duration_s) + 1e-9)
        self._t = frames.timestamp_s + CLAIM_HOLD_S
        self._ids = frames.can_id.astype(np.int64)
        self._data = [bytes(frames.data[i, :frames.dlc[i]]) for i in range(len(frames))]
        self.duration_s = float(self._t[-1] - CLAIM_HOLD_S) if len(frames) else 0.0
        self.name = automation_name() if name is None else int(name)
        self.claimer = AddressClaimer({"automation": (int(address), self.name)})
        self.sent = 0
        self.next_index = 0
        #: (run time, SteerState) at every change seen in GTRAC_AxleSteerStatus
        self.steer_states: list[tuple[float, int]] = []
        self.status_frames = 0
        self._status_layout = self.db[65296]
        self.finished = False

    @property
    def progress_s(self) -> float:
        """Scenario time of the last command sent, s."""
        return 0.0 if self.next_index == 0 else float(self._t[self.next_index - 1] - CLAIM_HOLD_S)

    def _send(self, frame: Frame) -> bool:
        return self._send_frame(frame)

    def _take(self, msg: can.Message, clock: BusClock) -> None:
        if msg.is_error_frame or msg.is_remote_frame or not msg.is_extended_id or len(msg.data) > 8:
            return
        now = self.now()
        for f in self.claimer.handle(now, msg.arbitration_id, bytes(msg.data)):
            self._send(f)
        if j1939.pgn_of(msg.arbitration_id) == 65296 and len(msg.data) == 8:
            self.status_frames += 1
            row = np.frombuffer(bytes(msg.data), np.uint8).reshape(1, 8)
            state = decode_message(self._status_layout, row)["SteerState"][0]
            state = -1 if np.isnan(state) else int(state)
            if not self.steer_states or self.steer_states[-1][1] != state:
                self.steer_states.append((clock.to_run(msg.timestamp, now), state))

    def _run(self) -> None:
        clock = BusClock()
        for f in self.claimer.start(0.0):
            self._send(f)
        n = len(self._t)
        while not self._stopping.is_set():
            due = float(self._t[self.next_index]) if self.next_index < n else self.now() + 0.05
            msg = self._sleep_recv(due)
            while msg is not None:
                self._take(msg, clock)
                msg = self._sleep_recv(0.0)
            if self.next_index >= n:
                break
            now = self.now()
            address = self.claimer.address("automation")
            while self.next_index < n and self._t[self.next_index] <= now:
                i = self.next_index
                self.next_index += 1
                if address is None:
                    raise BusError(f"the automation computer lost address 0x{AUTOMATION_ADDRESS:02X} and found "
                                   f"no free one: commands stopped at {self.progress_s:.2f} s")
                if now - self._t[i] > 0.02:
                    continue  # more than a period late: the next command is due
                can_id = (int(self._ids[i]) & ~0xFF) | address
                if self._send(Frame(float(self._t[i]), can_id, self._data[i])):
                    self.sent += 1
        self.finished = self.next_index >= n
