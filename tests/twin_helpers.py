"""Helpers of the twin tests: command frames as an automation computer (or a bad one)
sends them, and the twin's node run in virtual time."""

from __future__ import annotations

import can
import numpy as np

from gtrac_id.can import j1939
from gtrac_id.can.dbc import load_database
from gtrac_id.can.encode import BUS_SCHEDULE, encode_samples
from gtrac_id.model.scenario_types import hold, ramp
from gtrac_id.model.scenarios import Scenario, Setpoints
from gtrac_id.twin.driver import speed_command, steer_command

DB = load_database()


def steer_cmd(counter: int, front: float = 0.0, rear: float = 0.0, status: int = 1, source: int = 0x80,
              bad_checksum: bool = False) -> tuple[int, bytes]:
    """(can_id, data) of a GTRAC_SteerCommand (:func:`gtrac_id.twin.driver.steer_command`)."""
    m = steer_command(counter, front, rear, intended=bool(status), source=source, database=DB)
    return m.arbitration_id, _spoil(bytes(m.data), bad_checksum)


def speed_cmd(counter: int, speed: float = 0.0, max_accel: float = np.nan, source: int = 0x80,
              bad_checksum: bool = False) -> tuple[int, bytes]:
    """(can_id, data) of a GTRAC_SpeedCommand (signed speed; NaN max_accel: no limit)."""
    m = speed_command(counter, speed, max_accel_mps2=max_accel, source=source, database=DB)
    return m.arbitration_id, _spoil(bytes(m.data), bad_checksum)


def _spoil(data: bytes, bad_checksum: bool) -> bytes:
    if not bad_checksum:
        return data
    b = bytearray(data)
    b[7] ^= 0x50  # another checksum nibble, the counter kept
    return bytes(b)


def curvature_cmd(curvature_per_m: float, status: int = 1, source: int = 0x80) -> tuple[int, bytes]:
    """(can_id, data) of an ISO 11783-7 Guidance System Command (ISO 8855 curvature in)."""
    sched = BUS_SCHEDULE[44288]
    chunk = encode_samples(DB, 44288, np.zeros(1), {"CurvatureCmd": np.array([-1000.0 * curvature_per_m]),
                                                    "CurvatureCmdStatus": np.array([float(status)])},
                           schedule=type(sched)(44288, source, sched.priority, sched.period_s))
    return int(chunk.can_id[0]), bytes(chunk.data[0, :8])


def claim(address: int, name: int) -> tuple[int, bytes]:
    """(can_id, data) of Address Claimed."""
    return int(j1939.make_id(j1939.PGN_ADDRESS_CLAIMED, address, 6, 0xFF)), int(name).to_bytes(8, "little")


def name(function: int, identity: int = 7, arbitrary: int = 1) -> int:
    """A NAME of industry group 2 with the given function."""
    return int(j1939.encode_names(identity_number=identity, manufacturer_code=1, function=function,
                                  vehicle_system=1, industry_group=2, arbitrary_address_capable=arbitrary))


def commands_every_20ms(t0: float, t1: float, make, first_counter: int = 0, offset_s: float = 0.0):
    """[(t, can_id, data)] of steer and speed commands from ``make(k)`` -> (steer, speed), 20 ms apart."""
    out = []
    for k, t in enumerate(np.arange(t0, t1 - 1e-9, 0.02)):
        steer, speed = make(k + first_counter)
        out.append((float(t) + offset_s, *steer))
        out.append((float(t) + offset_s + 0.001, *speed))
    return out


def run_virtual(node, inputs, until_s: float, lead_s: float = 0.0):
    """Run a TwinNode in virtual time to ``until_s`` with ``inputs`` [(t, can_id, data)]
    delivered at their times; returns the frames it sent, in time order.

    With ``lead_s`` > 0 every message is built that long before it is due, as the
    real-time loop of :class:`gtrac_id.twin.Twin` builds it (:meth:`TwinNode.prepare`
    after every event); 0 builds each at its time."""
    inputs = sorted(inputs, key=lambda x: x[0])
    out = []
    i = 0
    if not node.started:
        node.start(0.0)
    while True:
        tn = min(node.next_frame(), node.next_build() - lead_s)
        tc = inputs[i][0] if i < len(inputs) else np.inf
        if min(tn, tc) > until_s:
            break
        if tc <= tn:
            t = tc
            out += node.advance(tc)
            node.handle(tc, tc, inputs[i][1], inputs[i][2])
            i += 1
        else:
            t = tn
            out += node.advance(tn)
        if lead_s > 0:
            node.prepare(t, lead_s)
    out += node.advance(until_s)
    return out


def frames_of(frames, pgn: int):
    """(times, source addresses, data rows) of the frames of one PGN."""
    sel = [f for f in frames if j1939.pgn_of(f.can_id) == pgn]
    t = np.array([f.time_s for f in sel])
    sa = np.array([f.can_id & 0xFF for f in sel], dtype=int)
    data = np.array([list(f.data) for f in sel], dtype=np.uint8).reshape(-1, 8)
    return t, sa, data


def decode_frames(frames, pgn: int):
    """(times, decoded signals) of one PGN among frames, with the project's decoder."""
    from gtrac_id.can.decode import decode_message

    t, _sa, data = frames_of(frames, pgn)
    return t, decode_message(DB[pgn], data)


def short_turn(front: float = 20.0, rear: float = 0.0, speed: float = 2.0, duration: float = 6.0) -> Scenario:
    """A turn test short enough for a live test: 0.5 m/s^2 up to ``speed``, the axles stepped at 1 s."""
    t_up = 0.2 + speed / 1.0
    return Scenario(
        "short_turn", "a short turn for the tests", "turn", Setpoints(front, rear, speed), duration,
        (hold("max_accel_mps2", 0, duration, 1.0), ramp("speed_cmd_mps", 0.2, t_up, speed, from_=0.0),
         hold("speed_cmd_mps", t_up, duration, speed), hold("front_axle_angle_cmd_deg", 1.0, duration, front),
         hold("rear_axle_angle_cmd_deg", 1.0, duration, rear), hold("command_status", 0, duration, 1)),
    )


class FailingBus(can.BusABC):
    """A bus whose transmit path breaks after a few frames, like a socketcan bus gone off."""

    def __init__(self, channel: str, good_frames: int = 20) -> None:
        self.inner = can.Bus(interface="virtual", channel=channel)
        self.good = good_frames
        self.channel_info = f"failing bus {channel}"
        super().__init__(channel=channel)

    def send(self, msg, timeout=None):
        if self.good <= 0:
            raise can.CanOperationError("Transmit buffer full")
        self.good -= 1
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout):
        return self.inner._recv_internal(timeout)

    def shutdown(self):
        self.inner.shutdown()
        super().shutdown()
