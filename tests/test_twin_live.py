"""The twin, driver and recorder on python-can's virtual bus, in real time (seconds each).

No test here depends on the machine's load: they wait for what they look for (polling,
with a deadline of :data:`DEADLINE_S` that only bounds a hang), and assert what the twin
does and in which order, on its own schedule (run time), never how late the bus saw it.
The timings (send jitter, command-to-response latency, the watchdog's and the address
claims' latency as the bus sees them, how soon a failing bus is given up) are measured
by ``python benchmarks/twin.py``.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
import uuid

import can
import numpy as np
import pytest

import gtrac_id
from gtrac_id.can import j1939
from gtrac_id.can.dbc import load_database
from gtrac_id.can.decode import decode_message
from gtrac_id.bus.encode_channels import MESSAGE_OFFSETS_S, default_node_names
from gtrac_id.can.io import read_log
from gtrac_id.cli import main
from gtrac_id.errors import BusError
from gtrac_id.sim.logs import write_scenario_log
from gtrac_id.twin import Driver, Recorder, Twin
from gtrac_id.twin.bus import fifo_policy, raise_thread_priority
from gtrac_id.twin.node import MAX_LEAD_S
from twin_helpers import FailingBus, claim, short_turn, speed_cmd, steer_cmd

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

WATCHDOG_S = 0.200  # no valid command for this long stops the tractor (docs/twin.md)
#: The longest a test waits for what it looks for, s: it bounds a hang, not a timing.
DEADLINE_S = 120.0


def _until(condition, timeout: float = DEADLINE_S, what: str = "the condition"):
    """Poll ``condition()`` until it returns a true value (returned), for at most ``timeout`` s."""
    end = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > end:
            raise AssertionError(f"{what} did not come within {timeout:g} s")
        time.sleep(0.005)


def _channel() -> str:
    return f"gtrac-test-{uuid.uuid4().hex[:10]}"


def _bus(channel: str) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel)


class Monitor:
    """Every frame of a virtual channel, with its bus timestamp, from a background thread."""

    def __init__(self, channel: str) -> None:
        self.bus = _bus(channel)
        self.frames: list[can.Message] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            m = self.bus.recv(0.02)
            if m is not None:
                self.frames.append(m)

    def close(self) -> list[can.Message]:
        self._stop.set()
        self._thread.join()
        self.bus.shutdown()
        return self.frames

    def stamp(self, can_id: int, data: bytes, timeout: float = DEADLINE_S) -> float:
        """The bus timestamp of the last copy seen of a frame (waits for it)."""
        def seen():
            for m in reversed(list(self.frames)):
                if m.arbitration_id == can_id and bytes(m.data) == data:
                    return m
            return None

        return _until(seen, timeout, "the frame").timestamp

    def of(self, pgn: int, source: int | None = None) -> list[can.Message]:
        return [m for m in list(self.frames) if j1939.pgn_of(m.arbitration_id) == pgn
                and (source is None or m.arbitration_id & 0xFF == source)]


def _send(bus, can_id: int, data: bytes) -> None:
    bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=True))


def _play(bus, seconds: float, make, k0: int = 0) -> None:
    """Send make(k) -> [(can_id, data), ...] every 20 ms for ``seconds`` (deadlines from a
    monotonic start)."""
    start = time.monotonic()
    k = 0
    while k * 0.02 < seconds - 1e-9:
        wait = start + k * 0.02 - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        for cid, data in make(k0 + k):
            _send(bus, cid, data)
        k += 1


# ----------------------------------------------------------------------------- a turn test

def _turn_metrics(df, t0: float, window: tuple[float, float]) -> dict[str, float]:
    """Mean axle angles, yaw rate, speed, heading change and the GNSS circle's radius over a
    window (s after ``t0``, the first steer command)."""
    t = df["time_s"].to_numpy() - t0
    w = (t >= window[0]) & (t <= window[1])

    def mean(c):
        v = df[c].to_numpy()[w]
        return float(np.nanmean(v))

    h = df["heading_deg"].to_numpy()[w]
    h = np.unwrap(np.radians(h[np.isfinite(h)]))
    x, y = df["x_m"].to_numpy()[w], df["y_m"].to_numpy()[w]
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    # algebraic circle fit: x^2 + y^2 = 2 a x + 2 b y + c
    sol = np.linalg.lstsq(np.column_stack([2 * x, 2 * y, np.ones_like(x)]), x * x + y * y, rcond=None)[0]
    radius = math.sqrt(sol[2] + sol[0] ** 2 + sol[1] ** 2)
    return {
        "front_deg": mean("front_axle_angle_deg"),
        "rear_deg": mean("rear_axle_angle_deg"),
        "yaw_rate_dps": mean("yaw_rate_dps"),
        "speed_mps": mean("ground_speed_mps"),
        "heading_change_deg": float(np.degrees(h[-1] - h[0])),
        "radius_m": radius,
    }


def test_a_turn_driven_live_and_recorded_gives_the_offline_simulations_metrics(tmp_path):
    scenario = short_turn(front=20.0, rear=0.0, speed=2.0, duration=6.0)
    ch = _channel()
    buses = [_bus(ch) for _ in range(3)]
    try:
        rec = Recorder(buses[2], tmp_path / "live.blf").start()
        twin = Twin(buses[0]).start()
        driver = Driver(buses[1], scenario).start()
        assert driver.wait(scenario.duration_s + DEADLINE_S), "the driver did not finish"
        driver.stop()
        stats = twin.stats()
        twin.stop()
        rec.stop()
    finally:
        for b in buses:
            b.shutdown()
    # 300 steer and 300 speed commands, 60 guidance commands, in order (the driver skips a
    # command it reaches more than a period late: how many a loaded machine makes it skip
    # is no property of the twin's)
    assert driver.finished and driver.next_index == 660 and 0 < driver.sent <= 660
    assert [s for _, s in driver.steer_states][-1] == 1  # automatic active to the end
    assert stats["commands_rejected"].get("checksum", 0) == 0 and stats["commands_rejected"].get("source", 0) == 0
    write_scenario_log(tmp_path / "offline.blf", scenario)
    live, _ = gtrac_id.decode(tmp_path / "live.blf")
    offline, _ = gtrac_id.decode(tmp_path / "offline.blf")
    # the same messages from the same addresses
    assert set(zip(live.pgn, live.source_address)) == set(zip(offline.pgn, offline.source_address))

    def first_cmd(df):
        return float(df.loc[df.pgn == 65297, "time_s"].iloc[0])

    m_live = _turn_metrics(live, first_cmd(live), (3.5, 5.9))
    m_off = _turn_metrics(offline, first_cmd(offline), (3.5, 5.9))
    assert abs(m_off["front_deg"] - 19.8) < 0.1 and abs(m_off["radius_m"] - 7.0) < 1.0  # a real turn
    for key, tol in (("front_deg", 0.05), ("rear_deg", 0.02), ("speed_mps", 0.01)):
        assert m_live[key] == pytest.approx(m_off[key], abs=tol), key
    for key in ("yaw_rate_dps", "heading_change_deg"):
        assert m_live[key] == pytest.approx(m_off[key], rel=0.01), key
    # The circle fit over this 40 deg arc moves by -0.6..+1.2 % with the phase of the
    # 10 Hz GNSS samples alone (1 cm position resolution; measured in virtual time, no
    # clock involved), so the radius gets 2.5 %; the positions themselves are compared
    # point by point below.
    assert m_live["radius_m"] == pytest.approx(m_off["radius_m"], rel=0.025)
    # every live 129025 position on the offline track at the same time after the first
    # command: the live commands act up to 1 ms (grid) + the build lead + 1 step later
    # than offline, and as late again as the driver's command lost its 20 ms phase on a
    # loaded machine; at 2 m/s, plus twice the 1.1 cm resolution
    tc = live.loc[live.pgn == 65297, "time_s"].to_numpy()
    phase = np.mod(tc - tc[0] + 0.01, 0.02) - 0.01  # (a command skipped by a late driver is no slip)
    slip_s = float(np.ptp(phase))

    def track(df):
        sel = (df.pgn == 129025).to_numpy()
        return (df["time_s"].to_numpy()[sel] - first_cmd(df), df["x_m"].to_numpy()[sel], df["y_m"].to_numpy()[sel])

    tl, xl, yl = track(live)
    to, xo, yo = track(offline)
    w = (tl > 0.0) & (tl < 5.9)
    err = np.hypot(xl[w] - np.interp(tl[w], to, xo), yl[w] - np.interp(tl[w], to, yo))
    assert w.sum() > 50 and err.max() < 2.0 * (MAX_LEAD_S + 0.002 + slip_s) + 2 * 0.011, (err.max(), slip_s)
    # (the status messages' period as the bus sees it: benchmarks/twin.py's send jitter)


# ----------------------------------------------------------------------------- misbehaviour

def _valid(k):
    return [steer_cmd(k, 2.0), speed_cmd(k, 1.0)]


BAD = {
    "checksum": lambda k: [steer_cmd(k, 15.0, bad_checksum=True), speed_cmd(k, 1.0, bad_checksum=True)],
    "frozen counter": lambda k: [steer_cmd(24, 15.0), speed_cmd(24, 1.0)],  # the last valid counter, again
    "foreign source": lambda k: [steer_cmd(k, 15.0, source=0x81), speed_cmd(k, 1.0, source=0x81)],
    "silent": lambda k: [],
}


@pytest.mark.parametrize(("misbehaviour", "lead_s"), [(m, MAX_LEAD_S) for m in BAD] + [("silent", 0.0)])
def test_a_misbehaving_automation_computer_is_ignored_and_stopped_by_the_watchdog(misbehaviour, lead_s):
    """(Each message built 2 ms ahead, the default, and once built at its time.)"""
    ch = _channel()
    tbus, abus = _bus(ch), _bus(ch)
    mon = Monitor(ch)
    try:
        twin = Twin(tbus, lead_s=lead_s).start()
        _until(lambda: len(mon.of(60928)) >= 5, what="the twin's address claims")
        _play(abus, 0.5, _valid)  # counters 0..24
        _play(abus, 0.6, BAD[misbehaviour], k0=25)
        setpoint = twin.node.gate.speed_setpoint_mps
        twin.stop()
    finally:
        frames = mon.close()
        tbus.shutdown()
        abus.shutdown()
    # the bus timestamp of the last valid command: the SpeedCommand after the last
    # SteerCommand that asks for the valid 2 deg (the bad ones ask for 15 deg), found by
    # content so that a frame the monitor missed on a loaded machine does not shift it
    commands = [m for m in frames if j1939.pgn_of(m.arbitration_id) in (65297, 65298)]
    steer = [i for i, m in enumerate(commands) if j1939.pgn_of(m.arbitration_id) == 65297]
    front_cmd = decode_message(load_database()[65297],
                               np.array([list(commands[i].data[:8]) for i in steer], np.uint8))["FrontAxleAngleCmd"]
    last = [i for i, v in zip(steer, front_cmd) if abs(v - 2.0) < 1e-6][-1]
    following = commands[last + 1] if last + 1 < len(commands) else None
    paired = following is not None and j1939.pgn_of(following.arbitration_id) == 65298
    t_last_valid = following.timestamp if paired else commands[last].timestamp
    status = [m for m in frames if j1939.pgn_of(m.arbitration_id) == 65296]
    state = np.array([m.data[4] >> 4 for m in status])
    front = np.array([int.from_bytes(m.data[0:2], "little") * 0.01 - 320 for m in status])
    ts = np.array([m.timestamp for m in status])
    assert np.all(state[(ts > t_last_valid - 0.3) & (ts < t_last_valid)] == 1)
    fault = np.flatnonzero(state == 2)
    assert fault.size and np.all(state[fault[0]:] == 2)
    t_fault = ts[fault[0]]
    # exactly on the schedule: the slot that showed the fault (run time), from the last valid command
    run_ts = t_fault - twin.epoch_s
    off = MESSAGE_OFFSETS_S[65296]
    slot = off + 0.02 * math.floor((run_ts - off) / 0.02 + 1e-6)
    last_run = t_last_valid - twin.epoch_s
    # never before the watchdog's time (it fires 2 ms early, decides up to 2 ms ahead);
    # how soon after it the bus sees the fault is the benchmark's (benchmarks/twin.py)
    assert slot - last_run >= WATCHDOG_S - 0.004
    assert front.max() < 2.0 + 0.02  # never toward the bad 15 deg
    assert setpoint < 1.0 - 0.1  # the controlled stop is under way


# ----------------------------------------------------------------------------- claims

def test_address_claims_requests_and_a_contest_live():
    ch = _channel()
    tbus, other = _bus(ch), _bus(ch)
    mon = Monitor(ch)
    names = default_node_names()
    try:
        twin = Twin(tbus).start()
        claims = _until(lambda: len(mon.of(60928)) >= 5 and mon.of(60928), what="the address claims")
        assert sorted(m.arbitration_id & 0xFF for m in claims) == [0x00, 0x03, 0x13, 0x1C, 0xF0]
        # a global request for Address Claimed: every node answers
        n0 = len(mon.of(60928))
        _send(other, j1939.make_id(j1939.PGN_REQUEST, 0x80, 6, 0xFF), (60928).to_bytes(3, "little"))
        answers = _until(lambda: len(mon.of(60928)) >= n0 + 5 and mon.of(60928)[n0:], what="the answers")
        assert sorted(m.arbitration_id & 0xFF for m in answers) == [0x00, 0x03, 0x13, 0x1C, 0xF0]
        # a higher NAME claims 0x13: the twin claims it again and keeps sending from it
        _send(other, *claim(0x13, names[0x13] + 1))
        t_c = mon.stamp(*claim(0x13, names[0x13] + 1))
        again = _until(lambda: [m for m in mon.of(60928, 0x13) if m.timestamp > t_c], what="the claim again")
        assert int.from_bytes(again[0].data, "little") == names[0x13]
        _until(lambda: [m for m in mon.of(65296, 0x13) if m.timestamp > again[0].timestamp],
               what="a status message from 0x13 after the claim")
        # a lower NAME claims 0x13: the steering node moves, silent for 250 ms on its new address
        _send(other, *claim(0x13, names[0x13] - 1))
        t_c = mon.stamp(*claim(0x13, names[0x13] - 1))
        moved = _until(lambda: [m for m in mon.of(60928) if m.timestamp > t_c
                                and int.from_bytes(m.data, "little") == names[0x13]], what="the node's new claim")
        new = moved[0].arbitration_id & 0xFF
        assert 128 <= new <= 247
        resumed = _until(lambda: [m.timestamp for m in mon.of(65296, new)], what="the steering status at its new address")
        # nothing from the lost address once the node has claimed its new one (a message
        # built for 0x13 is withdrawn), and its new address silent for 250 ms after the claim
        assert not [m for m in mon.of(65296, 0x13) if m.timestamp > moved[0].timestamp]
        assert min(resumed) - moved[0].timestamp >= 0.25 - 0.001
        twin.stop()
    finally:
        mon.close()
        tbus.shutdown()
        other.shutdown()


# ----------------------------------------------------------------------------- shutdown and errors

def test_lead_and_spin_are_bounded():
    from gtrac_id.errors import UsageError

    bus = _bus(_channel())
    try:
        for bad in ({"lead_s": MAX_LEAD_S + 1e-4}, {"lead_s": -0.001}, {"spin_s": 0.003}, {"spin_s": -1e-4}):
            with pytest.raises(UsageError, match="lead|spin"):
                Twin(bus, **bad)
    finally:
        bus.shutdown()


def test_the_loop_thread_under_real_time_priority(monkeypatch):
    """realtime_priority puts the loop's thread (only it) under SCHED_FIFO where the
    process may (here: root); where it may not, the loop ends and stop() says why in
    one line."""
    import gtrac_id.twin.twin as twin_module
    from gtrac_id.errors import UsageError

    ch = _channel()
    bus = _bus(ch)
    mon = Monitor(ch)
    try:
        with pytest.raises(UsageError, match="1..99"):
            Twin(bus, realtime_priority=100)
        if os.geteuid() == 0:
            twin = Twin(bus, realtime_priority=10).start()
            _until(lambda: len(mon.of(65296)) >= 5, what="five status messages")
            assert twin.running
            # SCHED_RESET_ON_FORK: what the loop's thread starts runs at the ordinary priority
            assert os.sched_getscheduler(twin._thread.native_id) == fifo_policy()
            assert os.sched_getparam(twin._thread.native_id).sched_priority == 10
            assert os.sched_getscheduler(0) != os.SCHED_FIFO  # the caller's thread untouched
            assert twin.stats()["realtime_priority"] == 10
            twin.stop()

        def refuse(*args):
            raise PermissionError(1, "Operation not permitted")

        monkeypatch.setattr(twin_module.os, "sched_setscheduler", refuse)
        twin = Twin(bus, realtime_priority=10).start()
        assert twin.wait(DEADLINE_S)
        with pytest.raises(UsageError) as info:
            twin.stop()
        text = str(info.value)
        assert text.startswith("real-time priority 10: ") and "not permitted" in text and "\n" not in text
    finally:
        mon.close()
        bus.shutdown()


@pytest.mark.parametrize("allowed", ["fifo", "nice", "none"])
def test_realtime_by_default_falls_back_silently(monkeypatch, allowed):
    """realtime=True (the default) raises the loop's thread as far as the system permits
    (SCHED_FIFO, else a negative niceness, else nothing), without an error either way,
    and the twin sends its frames in order as it does without (no timing asserted)."""
    from gtrac_id.twin import twin as twin_module

    seen = {}
    real_nice = os.getpriority(os.PRIO_PROCESS, 0)

    def fifo(pid, policy, param):
        if allowed != "fifo":
            raise PermissionError(1, "Operation not permitted")
        seen["fifo"] = (pid, policy, param.sched_priority)

    def setpriority(which, who, value):
        if allowed != "nice":
            raise PermissionError(1, "Operation not permitted")
        seen["nice"] = (which, who, value)

    monkeypatch.setattr(os, "sched_setscheduler", fifo)  # nothing really changes priority here
    monkeypatch.setattr(os, "setpriority", setpriority)
    monkeypatch.setattr(os, "getpriority", lambda which, who: seen.get("nice", (0, 0, real_nice))[2])
    ch = _channel()
    bus = _bus(ch)
    mon = Monitor(ch)
    try:
        twin = Twin(bus).start()
        _until(lambda: len(mon.of(65296)) >= 5, what="five status messages")
        assert twin.running
        twin.stop()
        st = twin.stats()
        assert st["realtime"] is True
        if allowed == "fifo":
            assert st["priority"] == f"SCHED_FIFO {twin_module.DEFAULT_RT_PRIORITY}"
            assert seen["fifo"] == (0, fifo_policy(), twin_module.DEFAULT_RT_PRIORITY)  # 0: the loop's thread
        elif allowed == "nice":
            assert st["priority"] == f"nice {twin_module.DEFAULT_NICE}"
            assert seen["nice"] == (os.PRIO_PROCESS, 0, twin_module.DEFAULT_NICE)
        else:
            assert st["priority"] is None and not seen
        status = mon.of(65296)
        counters = decode_message(load_database()[65296],
                                  np.array([list(m.data[:8]) for m in status], np.uint8))["Counter"].astype(int)
        # in order: every counter ahead of the one before (a slot skipped on a loaded machine advances it twice)
        assert all(1 <= (b - a) % 16 <= 7 for a, b in zip(counters, counters[1:]))
        assert all(b.timestamp >= a.timestamp for a, b in zip(status, status[1:]))
        assert st["frames_sent"] >= len(mon.of(65296))
    finally:
        mon.close()
        bus.shutdown()


@pytest.mark.skipif(not hasattr(os, "SCHED_RESET_ON_FORK"), reason="SCHED_RESET_ON_FORK is Linux's")
def test_what_a_real_time_thread_starts_runs_at_the_ordinary_priority():
    """A compiler or writer started from the twin's raised thread must not inherit
    SCHED_FIFO: on a machine whose real-time throttling is off it would take a core."""
    seen = {}

    def raised() -> None:
        seen["got"] = raise_thread_priority(10, -10)
        seen["self"] = os.sched_getscheduler(0)
        child = threading.Thread(target=lambda: seen.setdefault("thread", os.sched_getscheduler(0)))
        child.start()
        child.join()
        seen["process"] = subprocess.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
                                         capture_output=True, text=True, check=True).stdout.strip()

    t = threading.Thread(target=raised)
    t.start()
    t.join()
    if seen["got"] != "SCHED_FIFO 10":
        pytest.skip(f"SCHED_FIFO not permitted here (got {seen['got']})")
    assert seen["self"] == os.SCHED_FIFO | os.SCHED_RESET_ON_FORK
    assert seen["thread"] == os.SCHED_OTHER and seen["process"] == str(os.SCHED_OTHER)


class FloodBus(can.BusABC):
    """A bus with a frame always waiting (a flooded bus): receiving never blocks."""

    def __init__(self, channel: str) -> None:
        self.inner = can.Bus(interface="virtual", channel=channel)
        self.channel_info = f"flooded bus {channel}"
        self.flood = can.Message(arbitration_id=0x18FEF1F0, data=bytes(8), is_extended_id=True)
        super().__init__(channel=channel)

    def send(self, msg, timeout=None):
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout):
        self.flood.timestamp = time.time()
        return self.flood, False

    def shutdown(self):
        self.inner.shutdown()
        super().shutdown()


@pytest.mark.parametrize("fifo", [True, False])
def test_under_real_time_priority_the_loop_rests_when_it_never_blocks(monkeypatch, fifo):
    """Under SCHED_FIFO the loop sleeps RT_REST_S after RT_BUDGET_S without blocking
    (here: every receive counted as not blocking, on a flooded bus), whatever the
    kernel's throttling; at the ordinary priority it never needs to.  The priority is
    only pretended (no real-time thread in a test), so no timing is asserted, only that
    the rests come and the twin goes on sending."""
    from gtrac_id.twin import twin as twin_module

    monkeypatch.setattr(twin_module, "_BLOCKED_S", float("inf"))
    monkeypatch.setattr(twin_module, "raise_thread_priority", lambda *a: "SCHED_FIFO 10" if fifo else None)
    ch = _channel()
    bus = FloodBus(ch)
    mon = Monitor(ch)
    try:
        twin = Twin(bus).start()
        _until(lambda: len(mon.of(65296)) >= 5, what="five status messages")
        if fifo:
            _until(lambda: twin.stats()["forced_rests"] >= 3, what="three rests")
        twin.stop()
        st = twin.stats()
        assert st["frames_received"] > 0 and st["frames_sent"] >= 5
        assert (st["forced_rests"] >= 3) if fifo else (st["forced_rests"] == 0)
        # no more rests than the budget allows: one per RT_BUDGET_S of the run at most
        assert st["forced_rests"] <= st["run_s"] / twin_module.RT_BUDGET_S + 1
    finally:
        mon.close()
        bus.shutdown()


def test_realtime_off_leaves_the_loop_thread_alone(monkeypatch):
    calls = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: calls.append(a))
    monkeypatch.setattr(os, "setpriority", lambda *a: calls.append(a))
    ch = _channel()
    bus = _bus(ch)
    mon = Monitor(ch)
    try:
        twin = Twin(bus, realtime=False).start()
        _until(lambda: len(mon.of(65296)) >= 3, what="three status messages")
        twin.stop()
        assert calls == [] and twin.stats()["priority"] is None and twin.stats()["realtime"] is False
    finally:
        mon.close()
        bus.shutdown()


def test_clean_shutdown_leaves_the_bus_to_its_owner():
    ch = _channel()
    tbus = _bus(ch)
    mon = Monitor(ch)
    with Twin(tbus) as twin:
        _until(lambda: mon.frames, what="the twin's frames")
        assert twin.running
    t_stopped = time.time()
    assert not twin.running and twin.error is None
    twin.stop()  # again: nothing happens
    # a marker sent after the stop: the monitor has seen everything sent before it
    marker = _bus(ch)
    _send(marker, 0x18FF0081, b"marker!!")
    _until(lambda: any(m.arbitration_id == 0x18FF0081 for m in mon.frames), what="the marker")
    marker.shutdown()
    frames = [m for m in mon.close() if m.arbitration_id != 0x18FF0081]
    assert frames and max(m.timestamp for m in frames) <= t_stopped
    tbus.send(can.Message(arbitration_id=0x18FF0080, data=b"\0" * 8))  # still the caller's, still open
    tbus.shutdown()


def test_a_bus_error_ends_the_twin_with_a_one_line_error():
    bus = FailingBus(_channel())
    twin = Twin(bus).start()
    assert twin.wait(DEADLINE_S)  # it gives up by itself (after 100 ms of failures: benchmarks/twin.py)
    with pytest.raises(BusError) as info:
        twin.stop()
    text = str(info.value)
    assert "\n" not in text and text.startswith("failing bus") and "Transmit buffer full" in text
    assert twin.stats()["tx_errors"] > 0
    bus.shutdown()


def test_cli_bus_errors_are_one_line(monkeypatch, capsys):
    assert main(["twin", "--interface", "no-such-interface", "--channel", "x"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("error: no-such-interface x: cannot open the bus:")
    import gtrac_id.twin.bus as busmod

    monkeypatch.setattr(busmod, "open_bus", lambda interface, channel, bitrate=None: FailingBus(channel))
    assert main(["twin", "--interface", "virtual", "--channel", _channel()]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: failing bus") and "bus error while sending: Transmit buffer full" in err[-1]


def test_cli_twin_stops_cleanly_on_ctrl_c(capsys, tmp_path):
    ch = _channel()
    mon = Monitor(ch)
    done = threading.Event()

    def interrupt_when_sending() -> None:  # Ctrl-C once the twin has sent 100 frames
        end = time.monotonic() + DEADLINE_S
        while not done.is_set() and time.monotonic() < end:
            if len(mon.frames) > 100:
                os.kill(os.getpid(), signal.SIGINT)
                return
            time.sleep(0.01)

    timer = threading.Thread(target=interrupt_when_sending, daemon=True)
    timer.start()
    try:
        rc = main(["twin", "--interface", "virtual", "--channel", ch, "--duration", "60",
                   "--stats-json", str(tmp_path / "s.json")])
    finally:
        done.set()
        timer.join()
        frames = mon.close()
    assert rc == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("twin: stopped by Ctrl-C after") and "frames sent" in err[-1]
    assert len(frames) > 100 and (tmp_path / "s.json").is_file()
    assert ch not in can.interfaces.virtual.channels or len(can.interfaces.virtual.channels[ch]) == 0


# ----------------------------------------------------------------------------- recorder and CLI

def test_the_recorder_writes_every_format_the_decoder_reads(tmp_path):
    ch = _channel() + "-7654321"  # trailing digits that are no CAN channel number (BLF has 16 bits)
    sender, reference = _bus(ch), _bus(ch)  # the virtual bus stamps every copy of a frame alike
    paths = [tmp_path / f"rec{s}" for s in (".log", ".asc", ".blf", ".mcap")]
    recs = [Recorder(_bus(ch), p).start() for p in paths]
    sent = []
    for k in range(40):
        cid, data = steer_cmd(k, 0.5 * k)
        _send(sender, cid, data)
        sent.append((cid, data))
        time.sleep(0.002)
    _until(lambda: all(r.frames == 40 for r in recs), what="every frame in every recorder")
    for r in recs:
        r.stop()
        r.bus.shutdown()
    stamps = []
    while (m := reference.recv(0)) is not None:
        stamps.append(m.timestamp)
    sender.shutdown()
    reference.shutdown()
    assert len(stamps) == 40
    for p, r in zip(paths, recs):
        chunks = list(read_log(p))
        ids = np.concatenate([c.can_id for c in chunks])
        data = np.concatenate([c.data[:, :8] for c in chunks])
        ts = np.concatenate([c.timestamp_s for c in chunks])
        assert r.frames == 40 and ids.tolist() == [s[0] for s in sent], p.suffix
        assert [bytes(d) for d in data] == [s[1] for s in sent], p.suffix
        expect = np.array(stamps)
        if p.suffix == ".asc":  # python-can writes ASC times from the first frame
            expect = expect - expect[0]
            ts = ts - ts[0]
        np.testing.assert_allclose(ts, expect, rtol=0, atol=2e-6, err_msg=p.suffix)  # microseconds, as written


def test_cli_drive_with_twin_and_record(tmp_path, capsys):
    out = tmp_path / "drive.log"
    rc = main(["drive", "--interface", "virtual", "--channel", _channel(), "--scenario", "turn_20_0",
               "--duration", "1.5", "--with-twin", "--record", str(out)])
    assert rc == 0
    err = capsys.readouterr().err
    assert "drive: turn_20_0" in err and "1 at" in err
    df, summary = gtrac_id.decode(out)
    pgns = set(df.pgn)
    assert {65296, 65297, 65298, 61444} <= pgns
    cmd = df.loc[df.pgn == 65297, "time_s"].to_numpy()
    # 1.5 s of 20 ms commands (fewer when a late driver skips some: their count and
    # period as the bus sees them are the benchmark's)
    assert 0 < cmd.size <= 76
    assert main(["record", "--interface", "virtual", "--channel", _channel(), "-o", str(tmp_path / "x.txt"),
                 "--duration", "0.1"]) == 2
    assert "cannot record to .txt" in capsys.readouterr().err


def test_workers_keep_the_collector_off_the_process_objects_while_they_run():
    """A full garbage collection walks every object of the process (tens of ms with the
    model loaded): while a worker runs the objects are frozen out of it, and handed back
    when the last one stops, but not when someone else had frozen them before."""
    import gc

    assert gc.get_freeze_count() == 0, "objects were left frozen before this test"
    ch = _channel()
    buses = [_bus(ch) for _ in range(3)]
    try:
        twin = Twin(buses[0]).start()
        frozen = gc.get_freeze_count()
        assert frozen > 10_000  # the model, pandas, numpy...: far more than the loop makes
        driver = Driver(buses[2], short_turn(duration=3.0)).start()
        twin.stop()
        assert gc.get_freeze_count() > frozen // 2  # the driver still runs (a few frozen objects die)
        driver.stop()
        assert gc.get_freeze_count() == 0
        gc.freeze()  # someone else's freeze is left alone
        mine = gc.get_freeze_count()
        with Twin(buses[0]):
            pass
        assert gc.get_freeze_count() > mine // 2
        gc.unfreeze()
        twin = Twin(buses[0])
        twin.freeze_gc = False
        with twin:
            assert gc.get_freeze_count() == 0
    finally:
        gc.unfreeze()
        for b in buses:
            b.shutdown()
