"""The twin on python-can's virtual bus: send jitter, command-to-response latency, real-time factor.

    python benchmarks/twin.py                     # about 20 s
    python benchmarks/twin.py --seconds 30 --full-turn turn_20_0   # plus a whole turn test live
    python benchmarks/twin.py --lead-ms 0 --spin-ms 0             # each message built at its deadline
    python benchmarks/twin.py --rt-priority 50                    # the twin's thread under SCHED_FIFO (root)
    python benchmarks/twin.py --busy --seconds 8 --repeats 3      # jitter with 0 and one busy process per core
    python benchmarks/twin.py --busy --harness-rt 5               # ... the harness's threads at SCHED_FIFO 5

Everything runs in this one process (the virtual interface does not cross processes):
the twin (:class:`gtrac_id.twin.Twin`), an automation computer and a listener, each on
its own ``VirtualBus`` of one channel.

1. **Send-period jitter at 50 Hz.**  The automation computer drives steady commands
   (its frames made before the run, so that this harness's own Python work, which holds
   the interpreter lock the twin's thread needs, stays small); the listener takes the
   bus timestamp of every frame of the twin's 20 ms messages
   (EEC1, VDC2, GTRAC_AxleSteerStatus, GTRAC_DriveStatus).  Jitter is
   ``|interval - 20 ms|`` between consecutive frames of one message, p50 / p99 / max over
   all four.  The twin's own figure beside it: each frame's lateness after its scheduled
   time (``Twin.stats()``).
2. **Command-to-response latency.**  Every 0.5 s the front axle command steps by 3 deg
   (at a random phase against the twin's schedule); the latency is the time from that
   command's bus timestamp to the first GTRAC_AxleSteerStatus whose front axle angle has
   moved.  By design it is the wait for the next 20 ms status slot (0..20 ms, the
   command acting from the next 1 ms model step, or up to 3 ms later when it comes
   within the 2 ms that a message is built ahead) plus the send lateness.
3. **Real-time factor.**  The twin's node (:class:`gtrac_id.twin.TwinNode`: the model at
   1 ms steps plus the encoding of every message) run in virtual time over a turn test's
   commands, simulated seconds per wall second; and the RK4 step of the model alone.
   Beside it the cost of encoding one sample of a single-frame message: the array path
   (:func:`gtrac_id.can.encode.encode_samples` of one row) and the one-row path the twin
   uses (:meth:`gtrac_id.bus.encode_channels.MessageEncoder.frames`), both from the same
   signals, and the node's whole build of one message (model steps included).
4. **Safety timings as the bus sees them** (what tests/test_twin_live.py asserts only
   in order and on the twin's own schedule, so that no test depends on the machine's
   load): the watchdog's fault latency (from the bus timestamp of the last valid command
   to the first GTRAC_AxleSteerStatus with SteerState 2; by design 200 ms less the 2 ms
   margin, then the wait for the next 20 ms slot, plus the send lateness), the address
   claims' latency (from the twin's start to its last Address Claimed; from a higher
   NAME's claim of 0x13 to the twin's claim again; from a lower NAME's to the node's
   claim of a new address), and how soon a failing bus is given up (from the start to
   the end of the twin's loop on a bus whose sending fails after 20 frames; by design
   100 ms of failures).
5. ``--full-turn NAME``: the whole turn test live (twin, driver, recorder), its log's
   metrics against ``gtrac-id simulate``'s log of the same scenario (``metrics``'s
   :func:`gtrac_id.analysis.metrics.log_metrics`).

6. ``--busy [N]`` (only this): the 50 Hz jitter with 0 and N other processes keeping a
   core busy each (default one per core), for the baseline (a thread that sends one
   frame and then ``time.sleep(0.02)``, timed by the same listener), the twin as it runs
   by default and the twin with ``realtime=False``, alternating; ``--harness-rt N``
   runs the harness's threads (and so the threads they start) under SCHED_FIFO N.

Figures depend on the machine's load; the results JSON records the load average before
and after, and the twin's options (``--lead-ms``, ``--spin-ms``, ``--rt-priority``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
OUT = ROOT / "benchmarks" / "out"

import can  # noqa: E402

from gtrac_id.can import j1939  # noqa: E402
from gtrac_id.twin import Driver, Recorder, Twin, TwinNode  # noqa: E402
from twin_helpers import FailingBus  # noqa: E402

FAST_PGNS = (61444, 61449, 65296, 65299)


def _pct(a) -> dict:
    a = np.asarray(a, float)
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "p50_ms": float(np.percentile(a, 50) * 1e3), "p99_ms": float(np.percentile(a, 99) * 1e3),
            "max_ms": float(a.max() * 1e3)}


class Listener:
    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.frames: list[can.Message] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            m = self.bus.recv(0.05)
            if m is not None:
                self.frames.append(m)

    def close(self) -> list[can.Message]:
        self._stop.set()
        self._t.join()
        self.bus.shutdown()
        return self.frames


def live_figures(seconds: float, seed: int = 1, twin_options: dict | None = None) -> dict:
    from twin_helpers import speed_cmd, steer_cmd

    ch = f"bench-{uuid.uuid4().hex[:8]}"
    tbus, abus = (can.Bus(interface="virtual", channel=ch) for _ in range(2))
    listener = Listener(ch)
    rng = np.random.default_rng(seed)
    steps: list[tuple[float, float]] = []  # (command bus time, new front angle)
    # The automation computer's frames are made before the run: in one process its Python
    # work holds the interpreter lock that the twin's thread needs at its deadlines (and a
    # thread preempted while holding it stalls the twin), so the harness keeps it small.
    n = int(seconds / 0.02 + 1e-9) + 1
    plan, front, next_step = [], 0.0, 1.0
    for k in range(n):
        step = k * 0.02 >= next_step
        if step:
            front = 3.0 if front == 0.0 else 0.0
            next_step += 0.5
        msgs = [can.Message(arbitration_id=c, data=d, is_extended_id=True)
                for c, d in (steer_cmd(k, front), speed_cmd(k, 0.0))]
        plan.append((k * 0.02, front if step else None, msgs, rng.uniform(0.0, 0.019) if step else 0.0))
    twin = Twin(tbus, **(twin_options or {})).start()
    try:
        time.sleep(0.3)
        start = time.monotonic()
        for t_due, new, msgs, delay_s in plan:
            wait = start + t_due - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            if new is not None:
                # a random phase against the twin's schedule: this command delayed up to 19 ms
                time.sleep(delay_s)
            abus.send(msgs[0])
            if new is not None:
                steps.append((time.time(), new))
            abus.send(msgs[1])
        stats = twin.stats()
    finally:
        twin.stop()
        frames = listener.close()
        tbus.shutdown()
        abus.shutdown()
    jitter = []
    for pgn in FAST_PGNS:
        ts = np.array([m.timestamp for m in frames if j1939.pgn_of(m.arbitration_id) == pgn])
        jitter.append(np.abs(np.diff(ts) - 0.020))
    status = [(m.timestamp, int.from_bytes(bytes(m.data[0:2]), "little") * 0.01 - 320) for m in frames
              if j1939.pgn_of(m.arbitration_id) == 65296]
    st = np.array(status)
    lat = []
    for tc, _new in steps:
        before = st[st[:, 0] < tc]
        after = st[st[:, 0] >= tc]
        if not len(before) or not len(after):
            continue
        moved = np.flatnonzero(np.abs(after[:, 1] - before[-1, 1]) >= 0.01)
        if moved.size:
            lat.append(after[moved[0], 0] - tc)
    return {
        "seconds": seconds,
        "send_period_jitter_50hz": _pct(np.concatenate(jitter)),
        "send_lateness_twin": {"p50_ms": stats["lateness_p50_s"] * 1e3, "p99_ms": stats["lateness_p99_s"] * 1e3,
                               "max_ms": stats["lateness_max_s"] * 1e3},
        "command_to_response": _pct(lat),
        "commands_accepted": stats["commands_accepted"],
        "commands_rejected": stats["commands_rejected"],
        "slots_skipped": stats["slots_skipped"],
        "twin_busy_fraction": stats["busy_fraction"],
        "messages_withdrawn": stats.get("messages_withdrawn", {}),
        "twin_options": twin_options or {},
    }


class BusyProcesses:
    """``n`` other processes that keep a core busy each (``python -c "while True: pass"``),
    as other work on a twin PC does; stopped (by their own handles) on leaving."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.procs: list = []

    def __enter__(self):
        import subprocess

        # each at the ordinary scheduler whatever this process runs under (a busy loop that
        # inherited a real-time priority would take the cores from everything else)
        code = ("import os\ntry:\n    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))\n"
                "except (AttributeError, OSError):\n    pass\nwhile True:\n    pass\n")
        self.procs = [subprocess.Popen([sys.executable, "-c", code]) for _ in range(self.n)]
        time.sleep(0.5 if self.n else 0.0)  # running before the measurement starts
        return self

    def __exit__(self, *exc) -> None:
        for p in self.procs:
            p.kill()
        for p in self.procs:
            p.wait()


def naive_loop_jitter(seconds: float) -> dict:
    """The baseline in the same conditions: one 20 ms message sent by a thread that sleeps
    ``time.sleep(period)`` after each send (the frame made in the loop), on the virtual bus,
    timed by the same listener."""
    ch = f"bench-{uuid.uuid4().hex[:8]}"
    bus = can.Bus(interface="virtual", channel=ch)
    listener = Listener(ch)
    stop = threading.Event()

    def run() -> None:
        k = 0
        while not stop.is_set():
            bus.send(can.Message(arbitration_id=0x18FF1013, data=bytes([k & 0xFF] * 8), is_extended_id=True))
            k += 1
            time.sleep(0.020)

    t = threading.Thread(target=run, daemon=True)
    try:
        t.start()
        time.sleep(seconds)
        stop.set()
        t.join()
    finally:
        frames = listener.close()
        bus.shutdown()
    ts = np.array([m.timestamp for m in frames])
    return _pct(np.abs(np.diff(ts) - 0.020))


#: The runs of ``--busy``: the baseline, the twin as it runs by default, and the twin
#: with its real-time measures off (``realtime=False``: no raised priority).
LOAD_RUNS = (("naive sleep loop", None), ("twin (default)", {}), ("twin, realtime=False", {"realtime": False}))


def _in_thread(fn, fifo_priority: int | None):
    """``fn()`` in a new thread, under SCHED_FIFO at ``fifo_priority`` if given (the threads
    it starts inherit it), so that this process's main thread stays as it was."""
    from gtrac_id.twin.bus import raise_thread_priority

    box = {}

    def run() -> None:
        if fifo_priority is not None:
            got = raise_thread_priority(fifo_priority, 0)
            if not got or not got.startswith("SCHED_FIFO"):
                raise SystemExit(f"--harness-rt: SCHED_FIFO not permitted ({got})")
        try:
            box["v"] = fn()
        except BaseException as exc:  # noqa: BLE001 - handed to the caller
            box["e"] = exc

    t = threading.Thread(target=run)
    t.start()
    t.join()
    if "e" in box:
        raise box["e"]
    return box["v"]


def jitter_under_load(seconds: float, busy: int, repeats: int = 1, runs=LOAD_RUNS,
                      harness_rt: int | None = None) -> list[dict]:
    """The 50 Hz send-period jitter with 0 and ``busy`` other processes each keeping a core
    busy, for every run of ``runs``, alternating (repeated ``repeats`` times).

    ``harness_rt``: the harness's threads (the automation computer, the listener, the
    naive loop; the twin's thread starts from them) under SCHED_FIFO at this priority,
    as the whole process would be under ``chrt -f``: in one process they share the
    interpreter lock with the twin, and one that the system preempts while it holds the
    lock stalls the twin, whatever the twin's own priority.  On a rig they are other
    processes on the bus."""
    out = []
    for rep in range(repeats):
        for n in sorted({0, busy}):
            with BusyProcesses(n):
                for name, opts in runs:
                    load = os.getloadavg()[0]
                    if opts is None:
                        j = _in_thread(lambda: naive_loop_jitter(seconds), harness_rt)
                    else:
                        j = _in_thread(lambda: live_figures(seconds, twin_options=opts)["send_period_jitter_50hz"],
                                       harness_rt)
                    out.append({"run": name, "busy_processes": n, "repeat": rep, "load_average": load,
                                "harness_rt": harness_rt, **j})
                    print(f"  {n} busy, {name:<24} jitter p50 {j['p50_ms']:.3f} ms, p99 {j['p99_ms']:.3f} ms, "
                          f"max {j['max_ms']:.3f} ms ({j['n']} intervals, load {load:.2f})", file=sys.stderr)
    return out


def _first(frames, pred, after: float) -> float | None:
    for m in frames:
        if m.timestamp > after and pred(m):
            return m.timestamp
    return None


def _wait_for(pred, timeout_s: float = 30.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(0.005)
    raise RuntimeError("timed out")


def watchdog_latency(repeats: int = 5) -> dict:
    """Bus time from the last valid command to the first status frame with SteerState 2, s."""
    from twin_helpers import speed_cmd, steer_cmd

    out = []
    for _ in range(repeats):
        ch = f"bench-{uuid.uuid4().hex[:8]}"
        tbus, abus = (can.Bus(interface="virtual", channel=ch) for _ in range(2))
        listener = Listener(ch)
        twin = Twin(tbus).start()
        try:
            _wait_for(lambda: len([m for m in listener.frames if j1939.pgn_of(m.arbitration_id) == 60928]) >= 5)
            start = time.monotonic()
            for k in range(25):  # 0.5 s of valid commands, then silence
                wait = start + k * 0.02 - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                for c, d in (steer_cmd(k, 2.0), speed_cmd(k, 1.0)):
                    abus.send(can.Message(arbitration_id=c, data=d, is_extended_id=True))
            time.sleep(0.5)
        finally:
            twin.stop()
            frames = listener.close()
            tbus.shutdown()
            abus.shutdown()
        t_last = max(m.timestamp for m in frames if j1939.pgn_of(m.arbitration_id) == 65298)
        t_fault = _first(frames, lambda m: j1939.pgn_of(m.arbitration_id) == 65296 and m.data[4] >> 4 == 2, t_last)
        if t_fault is not None:
            out.append(t_fault - t_last)
    return _pct(out)


def claim_latencies() -> dict:
    """Bus times of the address claims, s: start to the last of the five, and the answers to
    a higher and a lower NAME's claim of 0x13."""
    from twin_helpers import claim

    from gtrac_id.bus.encode_channels import default_node_names

    names = default_node_names()
    ch = f"bench-{uuid.uuid4().hex[:8]}"
    tbus, other = (can.Bus(interface="virtual", channel=ch) for _ in range(2))
    listener = Listener(ch)

    def claims():
        return [m for m in listener.frames if j1939.pgn_of(m.arbitration_id) == 60928]

    def send_claim(name: int) -> float:
        c, d = claim(0x13, name)
        other.send(can.Message(arbitration_id=c, data=d, is_extended_id=True))
        return _wait_for(lambda: next((m.timestamp for m in listener.frames
                                       if m.arbitration_id == c and bytes(m.data) == d), None))

    try:
        t0 = time.time()
        twin = Twin(tbus).start()
        first = _wait_for(lambda: len(claims()) >= 5 and claims())
        t_up = max(m.timestamp for m in first) - t0
        t_hi = send_claim(names[0x13] + 1)
        again = _wait_for(lambda: _first(claims(), lambda m: m.arbitration_id & 0xFF == 0x13
                                         and int.from_bytes(m.data, "little") == names[0x13], t_hi))
        t_lo = send_claim(names[0x13] - 1)
        moved = _wait_for(lambda: _first(claims(), lambda m: m.arbitration_id & 0xFF != 0x13
                                         and int.from_bytes(m.data, "little") == names[0x13], t_lo))
        twin.stop()
    finally:
        listener.close()
        tbus.shutdown()
        other.shutdown()
    return {"start_to_claims_ms": t_up * 1e3, "claimed_again_ms": (again - t_hi) * 1e3,
            "moved_ms": (moved - t_lo) * 1e3}


def bus_error_give_up(repeats: int = 3) -> dict:
    """Wall time from the twin's start to the end of its loop on a failing bus, s."""
    out = []
    for _ in range(repeats):
        bus = FailingBus(f"bench-{uuid.uuid4().hex[:8]}")
        twin = Twin(bus).start()
        t0 = time.monotonic()
        twin.wait(30.0)
        out.append(time.monotonic() - t0)
        try:
            twin.stop()
        except Exception:  # the BusError it gave up with
            pass
        bus.shutdown()
    return _pct(out)


def encode_cost(n: int = 2000) -> dict:
    """Microseconds per single-frame sample: encode_samples (one row) vs MessageEncoder.frames."""
    from gtrac_id.can.dbc import load_database
    from gtrac_id.can.encode import encode_samples
    from gtrac_id.bus.encode_channels import MessageEncoder

    db = load_database()
    out = {}
    for pgn, sig in ((65296, {"FrontAxleAngle": 12.34, "RearAxleAngle": -3.21, "SteerMode": 3.0, "SteerState": 1.0}),
                     (61449, {"YawRate": 0.2, "LateralAcceleration": 0.5, "LongitudinalAcceleration": -0.1})):
        arrays = {k: np.array([v]) for k, v in sig.items()}
        enc = MessageEncoder(db, pgn)
        t0 = time.perf_counter()
        for i in range(n):
            encode_samples(db, pgn, np.array([0.01]), arrays, counter_start=i % 16)
        t1 = time.perf_counter()
        for i in range(n):
            enc.frames(arrays, 0.01, index=i)
        t2 = time.perf_counter()
        out[str(pgn)] = {"encode_samples_us": (t1 - t0) / n * 1e6, "message_encoder_us": (t2 - t1) / n * 1e6}
    return out


def realtime_factor(seconds: float = 20.0) -> dict:
    from gtrac_id.model import Params, initial_state, rk4_step
    from gtrac_id.model.scenarios import get_scenario
    from gtrac_id.twin.driver import command_frames
    from twin_helpers import run_virtual

    cf = command_frames(get_scenario("turn_20_0"))
    sel = cf.timestamp_s <= seconds
    inputs = [(float(cf.timestamp_s[i]), int(cf.can_id[i]), bytes(cf.data[i, :8])) for i in np.flatnonzero(sel)]
    node = TwinNode()
    t0 = time.perf_counter()
    frames = run_virtual(node, inputs, seconds)
    wall = time.perf_counter() - t0
    step = rk4_step(2, 0.001)
    x = np.array(initial_state(2), float)
    u = np.array([10.0, 0.0, 1.5])
    p = np.ascontiguousarray(Params().to_vector(), float)
    xo, yo = np.empty_like(x), np.empty(20)
    buf, ev = step.buffer()
    for i, a in enumerate((x, u, p)):
        buf.set_arg(i, memoryview(a))
    buf.set_res(0, memoryview(xo))
    buf.set_res(1, memoryview(yo))
    n = 20000
    t1 = time.perf_counter()
    for _ in range(n):
        ev()
        x[:] = xo
    step_s = (time.perf_counter() - t1) / n
    return {"node_simulated_s": seconds, "node_wall_s": wall, "node_realtime_factor": seconds / wall,
            "frames": len(frames), "node_us_per_message": wall / sum(node.sent.values()) * 1e6,
            "model_step_us": step_s * 1e6, "model_realtime_factor": 0.001 / step_s}


def full_turn(name: str, workdir: Path) -> dict:
    from gtrac_id.model.scenarios import get_scenario
    from gtrac_id.sim.logs import write_scenario_log

    scenario = get_scenario(name)
    ch = f"bench-{uuid.uuid4().hex[:8]}"
    buses = [can.Bus(interface="virtual", channel=ch) for _ in range(3)]
    live, offline = workdir / f"{name}_live.blf", workdir / f"{name}_offline.blf"
    try:
        rec = Recorder(buses[2], live).start()
        twin = Twin(buses[0]).start()
        driver = Driver(buses[1], scenario).start()
        driver.wait(scenario.duration_s + 10)
        driver.stop()
        twin.stop()
        rec.stop()
    finally:
        for b in buses:
            b.shutdown()
    write_scenario_log(offline, scenario)
    from gtrac_id.analysis.metrics import log_metrics

    a, b = log_metrics(live), log_metrics(offline)
    diff = {k: (a[k], b[k], None if a[k] is None or b[k] is None else a[k] - b[k])
            for k in sorted(a) if isinstance(a.get(k), float) or isinstance(b.get(k), float)}
    return {"scenario": name, "live": str(live), "offline": str(offline), "metrics_live_offline_diff": diff}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=15.0, help="length of the live run (default 15 s)")
    ap.add_argument("--full-turn", metavar="NAME", help="also drive this whole turn test live (86 s for turn_20_0)")
    ap.add_argument("--out", type=Path, default=OUT / "twin_results.json")
    ap.add_argument("--lead-ms", type=float, default=None, help="Twin(lead_s=): build each message this early "
                    "(default the twin's, 2 ms)")
    ap.add_argument("--spin-ms", type=float, default=None, help="Twin(spin_s=): poll the clock for the last "
                    "stretch (default the twin's, 0.2 ms)")
    ap.add_argument("--rt-priority", type=int, default=None, metavar="N",
                    help="Twin(realtime_priority=N): the twin's thread under SCHED_FIFO (needs root or CAP_SYS_NICE)")
    ap.add_argument("--live-only", action="store_true", help="only the live figures (1, 2)")
    ap.add_argument("--busy", type=int, nargs="?", const=os.cpu_count() or 1, default=None, metavar="N",
                    help="only the jitter with 0 and N other processes keeping a core busy each (default N: one "
                         "per core), the naive sleep loop and the twin with and without realtime, alternating")
    ap.add_argument("--repeats", type=int, default=1, help="with --busy: repeat the series (default 1)")
    ap.add_argument("--harness-rt", type=int, default=None, metavar="N",
                    help="with --busy: the harness's threads (automation computer, listener, naive loop) under "
                         "SCHED_FIFO N, as the process under chrt -f N (root or CAP_SYS_NICE)")
    args = ap.parse_args(argv)
    opts = {}
    if args.lead_ms is not None:
        opts["lead_s"] = args.lead_ms * 1e-3
    if args.spin_ms is not None:
        opts["spin_s"] = args.spin_ms * 1e-3
    if args.rt_priority is not None:
        opts["realtime_priority"] = args.rt_priority
    res = {"load_average": os.getloadavg(), "cpus": os.cpu_count()}
    if args.busy is not None:
        print(f"50 Hz send-period jitter, {args.seconds:g} s per run, 0 and {args.busy} busy processes:",
              file=sys.stderr)
        res["jitter_under_load"] = jitter_under_load(args.seconds, args.busy, args.repeats,
                                                     harness_rt=args.harness_rt)
        res["load_average_after"] = os.getloadavg()
        out = args.out.with_name(args.out.stem + "_busy.json") if args.out == OUT / "twin_results.json" else args.out
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(res, indent=1) + "\n")
        print(f"{out}", file=sys.stderr)
        return 0
    if not args.live_only:
        res["realtime"] = realtime_factor()
        print(f"real-time factor: node {res['realtime']['node_realtime_factor']:.1f}x "
              f"({res['realtime']['node_us_per_message']:.0f} us per message, model included), model step "
              f"{res['realtime']['model_step_us']:.1f} us ({res['realtime']['model_realtime_factor']:.0f}x)",
              file=sys.stderr)
        res["encode_one_sample"] = encode_cost()
        for pgn, c in res["encode_one_sample"].items():
            print(f"encode one sample of {pgn}: encode_samples {c['encode_samples_us']:.1f} us, "
                  f"MessageEncoder.frames {c['message_encoder_us']:.1f} us", file=sys.stderr)
    res["live"] = live_figures(args.seconds, twin_options=opts)
    j, c = res["live"]["send_period_jitter_50hz"], res["live"]["command_to_response"]
    late = res["live"]["send_lateness_twin"]
    print(f"50 Hz send-period jitter: p50 {j['p50_ms']:.3f} ms, p99 {j['p99_ms']:.3f} ms, max {j['max_ms']:.3f} ms "
          f"({j['n']} intervals; load average {res['load_average'][0]:.2f})", file=sys.stderr)
    print(f"send lateness: p50 {late['p50_ms']:.3f} ms, p99 {late['p99_ms']:.3f} ms, max {late['max_ms']:.3f} ms",
          file=sys.stderr)
    print(f"command-to-response: p50 {c['p50_ms']:.1f} ms, p99 {c['p99_ms']:.1f} ms, max {c['max_ms']:.1f} ms "
          f"({c['n']} steps)", file=sys.stderr)
    res["watchdog_latency"] = w = watchdog_latency()
    res["claims"] = cl = claim_latencies()
    res["bus_error_give_up"] = g = bus_error_give_up()
    print(f"watchdog fault after the last valid command (bus): p50 {w['p50_ms']:.1f} ms, max {w['max_ms']:.1f} ms "
          f"({w['n']} runs; by design 198..218 ms plus the send lateness)", file=sys.stderr)
    print(f"address claims: start to the five claims {cl['start_to_claims_ms']:.0f} ms, claimed again "
          f"{cl['claimed_again_ms']:.1f} ms, moved {cl['moved_ms']:.1f} ms after the contest", file=sys.stderr)
    print(f"failing bus given up after {g['p50_ms']:.0f} ms (max {g['max_ms']:.0f} ms; by design 100 ms of "
          "failures)", file=sys.stderr)
    if args.full_turn:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        res["full_turn"] = full_turn(args.full_turn, args.out.parent)
        def num(v) -> str:
            return "None" if v is None else f"{v:.6g}"

        for k, (lv, off, d) in res["full_turn"]["metrics_live_offline_diff"].items():
            print(f"  {k:<32} live {num(lv):>12}  offline {num(off):>12}  diff {num(d):>12}", file=sys.stderr)
    res["load_average_after"] = os.getloadavg()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=1) + "\n")
    print(f"{args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
