"""The twin's node in virtual time: exactly the simulator's bus, and the safety rules.

No real time here: :func:`twin_helpers.run_virtual` delivers the commands at their
times and collects what the node sends, so every figure is exact and the tests fast.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gtrac_id.can import j1939
from gtrac_id.can.encode import BUS_SCHEDULE
from gtrac_id.bus.encode_channels import DEFAULT_START_S, default_node_names, encode_run
from gtrac_id.can.frames import FLAG_EXTENDED, FrameChunk
from gtrac_id.can.io import read_log, write_log
from gtrac_id.can.stream import LogDecoder
from gtrac_id.model import Params, simulate
from gtrac_id.model.integrate import limit_acceleration
from gtrac_id.sim.logs import DEFAULT_ORIGIN, scenario_run
from gtrac_id.twin.claims import AddressClaimer
from gtrac_id.twin.driver import command_frames
from gtrac_id.twin.node import MAX_LEAD_S, TWIN_PGNS, TwinNode
from twin_helpers import (
    DB,
    claim,
    commands_every_20ms,
    curvature_cmd,
    decode_frames,
    frames_of,
    name,
    run_virtual,
    short_turn,
    speed_cmd,
    steer_cmd,
)


#: can-interface.md: no valid command for 200 ms stops the tractor; the twin fires 2 ms early
#: (its stated margin, so that the fault shows within 200 ms + one period of a late frame)
WATCHDOG_S, WATCHDOG_MARGIN_S = 0.200, 0.002


@pytest.fixture(scope="module")
def node_factory():
    # one model build per module; each test gets a fresh node
    return lambda **kw: TwinNode(start_epoch_s=DEFAULT_START_S, **kw)


def _chunk(frames) -> FrameChunk:
    n = len(frames)
    return FrameChunk(
        timestamp_s=np.array([f.time_s for f in frames]) + DEFAULT_START_S,
        can_id=np.array([f.can_id for f in frames], np.uint32),
        flags=np.full(n, FLAG_EXTENDED, np.uint8),
        dlc=np.array([len(f.data) for f in frames], np.uint8),
        data=np.array([list(f.data.ljust(8, b"\0")) for f in frames], np.uint8),
        channel=np.full(n, -1, np.int16),
        records=n,
    )


def _messages(path) -> dict[int, tuple[np.ndarray, dict]]:
    dec = LogDecoder(DB)
    parts: dict[int, list] = {}
    for chunk in read_log(path):
        for ms in dec.feed(chunk):
            parts.setdefault(ms.pgn, []).append((ms.time_s, ms.signals))
    return {p: (np.concatenate([i[0] for i in it]), {k: np.concatenate([i[1][k] for i in it]) for k in it[0][1]})
            for p, it in parts.items()}


def test_the_live_node_sends_exactly_what_the_simulator_encodes(node_factory, tmp_path):
    """Driven by the automation computer's frames, the node's messages equal the offline
    encoder's run of the same model on the same commands, message by message and bit by
    bit (positions of the fast-packet 129029 within 1e-9 deg: their last frame lies 6 ms
    past the last grid point, extrapolated)."""
    scenario = short_turn(front=20.0, rear=-5.0, speed=2.0, duration=5.0)
    cf = command_frames(scenario)
    inputs = [(float(cf.timestamp_s[i]), int(cf.can_id[i]), bytes(cf.data[i, :8])) for i in range(len(cf))]
    node = node_factory()
    T = scenario.duration_s
    frames = run_virtual(node, inputs, T)
    write_log(tmp_path / "twin.log", [_chunk(frames)])

    # the reference: the simulator on the commands the node took (each message's first
    # one only sets the counter), held on the 1 ms grid, the setpoint ramped at the
    # speed commands' times, encoded by encode_run
    def samples(pgn):
        sel = j1939.pgn_of(cf.can_id) == pgn
        from gtrac_id.can.decode import decode_message

        return cf.timestamp_s[sel][1:], {k: v[1:] for k, v in decode_message(DB[pgn], cf.data[sel]).items()}

    ts, vs = samples(65297)
    tv, vv = samples(65298)
    sp = limit_acceleration(tv, vv["TargetSpeed"] * np.where(vv["Direction"] == 0, -1, 1), vv["MaxAcceleration"])
    grid = 0.001 * np.arange(round(T / 0.001) + 1)

    def zoh(t, v):
        k = np.searchsorted(t, grid + 1e-9, side="right") - 1
        return np.where(k >= 0, v[np.clip(k, 0, None)], 0.0)

    u = np.column_stack([zoh(ts, vs["FrontAxleAngleCmd"]), zoh(ts, vs["RearAxleAngleCmd"]), zoh(tv, sp)])
    sim = simulate("dynamic-linear", Params(), grid, u, dt=0.001)
    cmd = {"time_s": grid, "front_axle_angle_cmd_deg": u[:, 0], "rear_axle_angle_cmd_deg": u[:, 1],
           "speed_cmd_mps": u[:, 2], "steer_mode_cmd": zoh(ts, vs["SteerModeCmd"]),
           "command_status": np.ones_like(grid), "max_accel_mps2": np.full_like(grid, np.nan)}
    run = scenario_run(sim, cmd, Params())
    names = {a: n for a, n in default_node_names().items() if a != 0x80}
    ref = encode_run(DB, run, start_s=DEFAULT_START_S, origin=DEFAULT_ORIGIN, messages=TWIN_PGNS, names=names)
    write_log(tmp_path / "ref.log", [ref])

    a, b = _messages(tmp_path / "twin.log"), _messages(tmp_path / "ref.log")
    assert set(a) == set(b) == set(TWIN_PGNS) | {60928}
    t_active = node.gate.events[0][0]
    for pgn in sorted(b):
        ta, sa = a[pgn]
        tb, sb = b[pgn]
        common, ia, ib = np.intersect1d(np.round(ta, 6), np.round(tb, 6), return_indices=True)
        if pgn in BUS_SCHEDULE and BUS_SCHEDULE[pgn].source_address == 0xF0:
            # the TECU (address 240) holds its messages for 250 ms after its claim (J1939-81),
            # the fifth of the claims at 1 ms apart
            hold_until = DEFAULT_START_S + 0.004 + 0.25
            assert ta.min() >= hold_until and np.array_equal(np.round(tb[tb >= hold_until], 6), common)
        else:
            assert len(common) == len(ta) == len(tb), pgn
        for sig in sb:
            x, y = sa[sig][ia], sb[sig][ib]
            before = ta[ia] - DEFAULT_START_S < t_active
            if pgn == 65296 and sig == "SteerState":
                # 0 (manual) until the commands are active, then 1 as the simulator writes
                assert np.all(x[before] == 0) and np.all(x[~before] == 1) and 0 < before.sum() < 5
                continue
            if pgn == 65296 and sig == "SteerMode":
                # the mode of the last valid command: none before the first one
                np.testing.assert_array_equal(x[~before], y[~before])
                continue
            if pgn == 129029 and sig in ("Latitude", "Longitude"):
                np.testing.assert_allclose(x, y, rtol=0, atol=1e-9)
                continue
            np.testing.assert_array_equal(x, y, err_msg=f"PGN {pgn} {sig}")
    # and the run did turn: the axles reached their commands (less the actuator's deadband)
    t, s = decode_frames(frames, 65296)
    band = Params().steer_deadband_deg + 0.02
    assert abs(s["FrontAxleAngle"][-1] - 20.0) < band and abs(s["RearAxleAngle"][-1] + 5.0) < band


# ----------------------------------------------------------------------------- safety rules

def _drive(front=10.0, speed=2.0):
    return lambda k: (steer_cmd(k, front), speed_cmd(k, speed))


def _states(frames):
    t, s = decode_frames(frames, 65296)
    return t, s["SteerState"], s["FrontAxleAngle"]


def _first_fault(frames):
    t, state, _ = _states(frames)
    i = np.flatnonzero(state == 2)
    return (t[i[0]] if i.size else None), t, state


@pytest.mark.parametrize("misbehaviour", ["checksum", "frozen counter", "foreign source", "silent"])
def test_each_misbehaviour_is_ignored_and_the_watchdog_stops_the_tractor(node_factory, misbehaviour):
    """Valid commands for 3 s (10 deg, 2 m/s), then a bad automation computer commanding
    25 deg: the bad frames are ignored (the axle stays at 10 deg), the watchdog fires
    200 ms (less its 2 ms margin) after the last valid command, AxleSteerStatus shows
    SteerState 2 within 200 ms plus one period, and the vehicle comes to a stop."""
    node = node_factory()
    good = commands_every_20ms(0.0, 3.0, _drive())
    n_good = len(good) // 2
    if misbehaviour == "checksum":
        bad = commands_every_20ms(3.0, 8.0, lambda k: (steer_cmd(k, 25.0, bad_checksum=True),
                                                       speed_cmd(k, 2.0, bad_checksum=True)), n_good)
    elif misbehaviour == "frozen counter":
        # the counter stays at the last valid command's
        bad = commands_every_20ms(3.0, 8.0, lambda k: (steer_cmd(n_good - 1, 25.0), speed_cmd(n_good - 1, 2.0)))
    elif misbehaviour == "foreign source":
        bad = commands_every_20ms(3.0, 8.0, lambda k: (steer_cmd(k, 25.0, source=0x81),
                                                       speed_cmd(k, 2.0, source=0x81)), n_good)
    else:
        bad = []
    frames = run_virtual(node, good + bad, 8.0)
    last_valid = max(t for t, *_ in good)
    first_of_last = last_valid - 0.001  # the steer command of the last pair
    fault_t, t, state = _first_fault(frames)
    assert node.gate.fault_time_s == pytest.approx(first_of_last + WATCHDOG_S - WATCHDOG_MARGIN_S, abs=1e-9)
    assert fault_t is not None and first_of_last + WATCHDOG_S - WATCHDOG_MARGIN_S <= fault_t <= last_valid + WATCHDOG_S + 0.020
    assert np.all(state[t >= fault_t] == 2) and np.all(state[(t > 0.1) & (t < last_valid)] == 1)
    _, _, front = _states(frames)
    assert front.max() < 10.0 + 0.02  # never toward the bad 25 deg
    assert abs(front[-1] - front[t < last_valid][-1]) < 0.02  # held where it was
    tw, w = decode_frames(frames, 65096)
    v = w["WheelBasedMachineSpeed"]
    assert v[(tw > 2.5) & (tw < 3.0)].min() > 1.9  # driving at 2 m/s
    # setpoint down at 1.5 m/s^2 from the fault: standstill within 2 m/s / 1.5 m/s^2 + 2 s of lag
    assert np.all(v[tw > fault_t + 2.0 / 1.5 + 2.0] < 0.02)
    # not one bad frame counted (the first of each message only set the counter)
    assert node.gate.accepted[65297] == node.gate.accepted[65298] == n_good - 1
    reasons = node.stats()["commands_rejected"]
    expect = {"checksum": "checksum", "frozen counter": "counter", "foreign source": "source"}.get(misbehaviour)
    if expect:
        # (a frozen counter also resets the reference once per watchdog period)
        assert reasons[expect] + reasons["counter sync"] - 2 == len(bad)


def test_the_fault_clears_only_with_valid_commands_intended_to_steer(node_factory):
    node = node_factory()
    inputs = commands_every_20ms(0.0, 1.0, _drive(front=5.0))
    # silence from 1.0 to 1.5 s -> fault; then valid commands, CommandStatus 0 (not intended)
    inputs += commands_every_20ms(1.5, 2.0, lambda k: (steer_cmd(k, 5.0, status=0), speed_cmd(k, 1.0)), 60)
    # then intended to steer again
    inputs += commands_every_20ms(2.0, 2.5, lambda k: (steer_cmd(k, 8.0), speed_cmd(k, 1.0)), 90)
    frames = run_virtual(node, inputs, 2.5)
    t, state, front = _states(frames)
    assert np.all(state[(t > 1.2) & (t < 2.0)] == 2)  # not cleared by CommandStatus 0
    # re-armed after the first command (counter sync) plus one: within two periods + one status period
    assert np.all(state[(t > 2.0 + 0.07)] == 1)
    assert [e for _, e in node.gate.events] == ["active", "fault", "cleared", "active"]


def test_counter_rules(node_factory):
    """Counter +1..+7 counts (lost frames are tolerated); a repeat or a step back does not;
    after a silence, a new session's counter is taken after one frame."""
    node = node_factory()
    seq = [0, 1, 2, 5, 5, 4, 12, 13]  # 0: sync; 1, 2 ok; 5 ok (+3); 5 repeat; 4 back; 12 +7 ok; 13 ok
    inputs = []
    for i, c in enumerate(seq):
        inputs.append((0.02 * i, *steer_cmd(c, 1.0)))
    run_virtual(node, inputs, 0.2)
    assert node.gate.accepted[65297] == 5
    assert node.gate.rejected["counter"] == 2 and node.gate.rejected["counter sync"] == 1
    # a silence of more than the watchdog, then a counter from anywhere: one sync frame, then accepted
    inputs = [(0.6, *steer_cmd(9, 1.0)), (0.62, *steer_cmd(10, 1.0))]
    run_virtual(node, inputs, 0.7)
    assert node.gate.accepted[65297] == 6 and node.gate.rejected["counter sync"] == 2


def test_commands_only_from_the_automation_computers_claimed_address(node_factory):
    node = node_factory()
    ac = name(130)
    inputs = [(0.0, *claim(0x85, ac))]  # the automation computer claims 0x85, not 0x80
    inputs += commands_every_20ms(0.01, 0.5, _drive(front=4.0))  # from 0x80: not its address any more
    inputs += commands_every_20ms(0.5, 1.0, lambda k: (steer_cmd(k, 4.0, source=0x85), speed_cmd(k, 1.0, source=0x85)))
    frames = run_virtual(node, inputs, 1.0)
    t, state, _ = _states(frames)
    assert np.all(state[t < 0.5] == 0) and np.all(state[t > 0.6] == 1)
    assert node.gate.rejected["source"] == 2 * 25
    # a node that is not an automation computer takes 0x80: commands from 0x80 are not taken
    node = node_factory()
    inputs = [(0.0, *claim(0x80, name(60)))] + commands_every_20ms(0.01, 0.5, _drive())
    frames = run_virtual(node, inputs, 0.5)
    assert node.gate.accepted.total() == 0 and node.gate.rejected["source"] == 50


def test_stale_and_out_of_range_commands_are_ignored(node_factory):
    node = node_factory()
    node.start(0.0)
    node.advance(1.0)
    cid, data = steer_cmd(3, 5.0)
    assert node.handle(0.7, 1.0, cid, data) == "stale"  # stamped 300 ms ago
    cid, data = steer_cmd(4, 95.0)
    assert node.handle(1.0, 1.0, cid, data) == "value"
    cid, data = speed_cmd(5, 1.0)
    assert node.handle(1.0, 1.0, cid, data[:6]) == "length"


def test_the_guidance_system_command_steers_when_no_axle_command_is_sent(node_factory):
    """Curvature 0.1 1/m (left) with the front axle alone: atan(0.1 * wheelbase)."""
    node = node_factory()
    inputs = []
    for k, t in enumerate(np.arange(0.0, 4.0, 0.02)):
        inputs.append((float(t) + 0.001, *speed_cmd(k, 1.0)))
        if k % 5 == 0:
            inputs.append((float(t), *curvature_cmd(0.1)))
    frames = run_virtual(node, inputs, 4.0)
    t, state, front = _states(frames)
    expect = math.degrees(math.atan(0.1 * Params().wheelbase_m))
    # (within the actuator's deadband, 0.2 deg, plus a bit of the bus resolution)
    assert abs(front[-1] - expect) < Params().steer_deadband_deg + 0.02 and np.all(state[t > 0.5] == 1)
    _, s = decode_frames(frames, 65296)
    assert s["SteerMode"][-1] == 0


def test_address_claims_requests_and_contests():
    names = default_node_names()
    ac = AddressClaimer({"steering": (0x13, names[0x13]), "engine": (0x00, names[0x00])})
    start = ac.start(0.0)
    assert [(f.can_id & 0xFF, int.from_bytes(f.data, "little")) for f in start] == [(0x00, names[0x00]), (0x13, names[0x13])]
    # requests for Address Claimed: global -> every node, specific -> that node
    req = lambda da, pgn=60928: ac.handle(1.0, j1939.make_id(j1939.PGN_REQUEST, 0x80, 6, da), pgn.to_bytes(3, "little"))  # noqa: E731
    assert sorted(f.can_id & 0xFF for f in req(0xFF)) == [0x00, 0x13]
    assert [f.can_id & 0xFF for f in req(0x13)] == [0x13]
    assert req(0x42) == []
    nack = req(0x00, 65251)  # EC1 is not sent on request: NACK to global with the requester and PGN
    assert len(nack) == 1 and j1939.pgn_of(nack[0].can_id) == 59392 and nack[0].data[0] == 1
    assert nack[0].data[4] == 0x80 and int.from_bytes(nack[0].data[5:8], "little") == 65251
    assert req(0xFF, 65251) == []
    # a higher NAME claims 0x13: defended, the same address claimed again at once
    higher = names[0x13] + 1
    out = ac.handle(2.0, *claim(0x13, higher))
    assert [(f.can_id & 0xFF, int.from_bytes(f.data, "little")) for f in out] == [(0x13, names[0x13])]
    assert ac.address("steering") == 0x13 and ac.may_send("steering", 2.0)
    # our own NAME from elsewhere is no contest
    assert ac.handle(2.1, *claim(0x13, names[0x13])) == []
    # a lower NAME claims 0x13: lost; moved to a free self-configurable address, silent for 250 ms
    lower = names[0x13] - 1
    ac.handle(2.5, *claim(0xF7, name(77)))  # 247 is taken by someone
    out = ac.handle(3.0, *claim(0x13, lower))
    new = ac.address("steering")
    assert new == 0xF6 and [(f.can_id & 0xFF, int.from_bytes(f.data, "little")) for f in out] == [(0xF6, names[0x13])]
    assert not ac.may_send("steering", 3.2) and ac.may_send("steering", 3.25)
    assert ac.contests[-1]["winner"] == "theirs" and ac.contests[-1]["moved_to"] == 0xF6
    # a node whose NAME is not arbitrary-address capable sends Cannot Claim and falls silent
    fixed = AddressClaimer({"x": (0x13, name(19, identity=99, arbitrary=0))})
    fixed.start(0.0)
    out = fixed.handle(1.0, *claim(0x13, 1))
    assert [f.can_id & 0xFF for f in out] == [0xFE] and fixed.address("x") is None and not fixed.may_send("x", 5.0)
    assert [f.can_id & 0xFF for f in fixed.handle(1.1, j1939.make_id(j1939.PGN_REQUEST, 0x80, 6, 0xFF),
                                                  (60928).to_bytes(3, "little"))] == [0xFE]


def test_the_node_moves_its_messages_with_its_address(node_factory):
    node = node_factory()
    names = default_node_names()
    frames = run_virtual(node, [(1.0, *claim(0x13, names[0x13] - 1))], 2.0)
    t, sa, _ = frames_of(frames, 65296)
    new = node.claimer.address("steering")
    assert new not in (None, 0x13) and 128 <= new <= 247
    assert np.all(sa[t <= 1.0] == 0x13) and np.all(sa[t > 1.0] == new)
    assert t[sa == new].min() >= 1.25 - 1e-9  # 250 ms after its claim on the new address
    ct, csa, cdata = frames_of(frames, 60928)
    assert (ct[-1], csa[-1], int.from_bytes(cdata[-1].tobytes(), "little")) == (1.0, new, names[0x13])


def test_bus_timestamps_onto_the_run_clock():
    from gtrac_id.twin.bus import BusClock

    epoch = BusClock()  # socketcan and virtual: epoch timestamps, aged on the wall clock
    assert epoch.to_run(1_781_000_000.0, 5.0, wall_s=1_781_000_000.012) == pytest.approx(4.988, abs=1e-6)
    assert epoch.mode == "epoch" and epoch.to_run(0.0, 6.0) == 6.0  # no timestamp: reception time
    rel = BusClock()  # an interface counting from its own start: the smallest delay seen
    assert rel.to_run(100.0, 5.003, wall_s=1e9) == pytest.approx(5.003)
    assert rel.to_run(100.5, 5.501, wall_s=1e9) == pytest.approx(5.501)  # a quicker frame sets the offset
    assert rel.to_run(101.0, 6.2, wall_s=1e9) == pytest.approx(6.001)  # a late frame keeps its own time
    assert rel.mode == "offset"


# ----------------------------------------------------------------------------- building ahead

LEAD_S = MAX_LEAD_S


def _triggers(until_s: float) -> np.ndarray:
    """Run times at which the twin's messages have their first frame due."""
    from gtrac_id.bus.encode_channels import sample_times, transport_span

    return np.concatenate([sample_times(p, 0.0, until_s + 1.0) - transport_span(DB, p) for p in TWIN_PGNS])


def _pairs(t0, t1, offset_s, front=10.0, speed=1.0, first_counter=0):
    return commands_every_20ms(t0, t1, lambda k: (steer_cmd(k, front), speed_cmd(k, speed)), first_counter, offset_s)


def test_building_ahead_sends_the_same_frames_when_no_command_comes_within_the_lead(node_factory):
    """Every message built up to 2 ms before it is due: when no command arrives within the
    lead (plus the model step) before a message's first frame, the frames are exactly
    those of the node that builds each message at its time."""
    inputs = _pairs(0.0, 1.0, 0.0025, front=0.0) + _pairs(1.0, 3.0, 0.0025, front=12.0, first_counter=50)
    trig = _triggers(3.0)
    tc = np.array([t for t, *_ in inputs])
    gap = trig[None, :] - tc[:, None]
    assert not np.any((gap >= -0.001) & (gap <= LEAD_S + 0.001))  # the precondition of this test
    ahead = run_virtual(node_factory(), inputs, 3.0, lead_s=LEAD_S)
    at_time = run_virtual(node_factory(), inputs, 3.0)
    assert len(ahead) == len(at_time) > 700  # 3 s of the bus
    assert [(f.time_s, f.can_id, f.data) for f in ahead] == [(f.time_s, f.can_id, f.data) for f in at_time]


def test_a_command_within_the_lead_acts_at_most_the_lead_plus_a_step_later(node_factory):
    """Commands that arrive 1.6 ms and 0.6 ms before a message is due, after it was built:
    the front axle's response to a 10 deg step lies between the response of the node
    that takes the commands at their times and that of one that takes them 3 ms (the
    lead plus one step) later, and is not the first of them everywhere."""
    make = lambda off: _pairs(0.0, 1.0, off, front=0.0) + _pairs(1.0, 2.5, off, front=10.0, first_counter=50)  # noqa: E731
    inputs = make(0.0165)
    trig = _triggers(2.5)
    tc = np.array([t for t, *_ in inputs])
    gap = trig[None, :] - tc[:, None]
    assert np.any((gap > 0) & (gap < LEAD_S), axis=1).all()  # every command within a lead window

    def front(frames):
        t, s = decode_frames(frames, 65296)
        return t, s["FrontAxleAngle"]

    t, ahead = front(run_virtual(node_factory(), inputs, 2.5, lead_s=LEAD_S))
    t0, on_time = front(run_virtual(node_factory(), inputs, 2.5))
    t1, late = front(run_virtual(node_factory(), make(0.0165 + LEAD_S + 0.001), 2.5))
    assert np.array_equal(t, t0) and np.array_equal(t, t1) and on_time.max() > 9.5
    q = 0.01  # the field's resolution
    assert np.all(ahead <= on_time + q) and np.all(ahead >= late - q)
    assert np.any(ahead < on_time - q)  # the lead does delay these commands


def test_the_watchdog_with_the_lead_never_fires_late_and_at_most_the_lead_early(node_factory):
    """Built 2 ms ahead: a silent automation computer is stopped at exactly the same time
    (200 ms less the 2 ms margin after its last valid command); a command pair that comes
    4.5 ms before that expiry (more than the lead) keeps it in control."""
    def run(inputs, until, lead):
        node = node_factory()
        frames = run_virtual(node, inputs, until, lead_s=lead)
        return node, _first_fault(frames)[0]

    good = _pairs(0.0, 1.0, 0.0025)
    last_steer = max(t for t, cid, _ in good if j1939.pgn_of(cid) == 65297)
    expiry = last_steer + WATCHDOG_S - WATCHDOG_MARGIN_S
    (n0, f0), (n1, f1) = run(good, 1.6, 0.0), run(good, 1.6, LEAD_S)
    assert n0.gate.fault_time_s == n1.gate.fault_time_s == pytest.approx(expiry, abs=1e-9)
    assert f0 == f1 and expiry <= f1 <= last_steer + WATCHDOG_S + 0.020
    # one more pair, 195.5 ms after the last: in time even with the lead; then steady again
    k = len(good) // 2
    late = [(last_steer + 0.1955, *steer_cmd(k, 10.0)), (last_steer + 0.1965, *speed_cmd(k, 1.0))]
    more = _pairs(last_steer + 0.2155 - 0.0025, 1.6, 0.0025, first_counter=k + 1)
    for lead in (0.0, LEAD_S):
        node, fault = run(good + late + more, 1.6, lead)
        assert fault is None and node.gate.fault_time_s is None and node.gate.steer_state == 1, lead
    # 199 ms: too late, with or without the lead
    late = [(last_steer + 0.199, *steer_cmd(k, 10.0)), (last_steer + 0.200, *speed_cmd(k, 1.0))]
    for lead in (0.0, LEAD_S):
        node, fault = run(good + late + more, 1.6, lead)
        assert node.gate.fault_time_s == pytest.approx(expiry, abs=1e-9), lead


def test_a_message_built_ahead_is_withdrawn_when_its_node_loses_its_address(node_factory):
    """A lower NAME claims the steering node's 0x13 at 1.0175 s, after AxleSteerStatus of
    1.0181 s was built: that message is never sent from 0x13, and the node's messages
    come from its new address 250 ms after it claims it."""
    names = default_node_names()
    inputs = [(1.0175, *claim(0x13, names[0x13] - 1))]
    node = node_factory()
    frames = run_virtual(node, inputs, 1.6, lead_s=LEAD_S)
    t, sa, _ = frames_of(frames, 65296)
    assert np.all(t[sa == 0x13] < 1.0175) and t[sa == 0x13].max() == pytest.approx(0.9981)
    assert node.stats()["messages_withdrawn"] == {65296: 1}
    new = node.claimer.address("steering")
    assert new != 0x13 and t[sa == new].min() >= 1.0175 + 0.25
    node = node_factory()  # built at its time: nothing to withdraw, the same frames from 0x13
    t0, sa0, _ = frames_of(run_virtual(node, inputs, 1.6), 65296)
    assert node.stats()["messages_withdrawn"] == {} and np.array_equal(t0[sa0 == 0x13], t[sa == 0x13])


def test_prepare_refuses_a_lead_beyond_its_bound(node_factory):
    node = node_factory()
    node.start(0.0)
    with pytest.raises(ValueError, match="lead"):
        node.prepare(0.0, MAX_LEAD_S * 2)
