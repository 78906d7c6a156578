"""The twin on python-can's virtual bus: send jitter, command-to-response latency, real-time factor.

    python benchmarks/twin.py                     # about 20 s
    python benchmarks/twin.py --seconds 30 --full-turn turn_20_0   # plus a whole turn test live

Everything runs in this one process (the virtual interface does not cross processes):
the twin (:class:`gtrac_id.twin.Twin`), an automation computer and a listener, each on
its own ``VirtualBus`` of one channel.

1. **Send-period jitter at 50 Hz.**  The automation computer drives steady commands;
   the listener takes the bus timestamp of every frame of the twin's 20 ms messages
   (EEC1, VDC2, GTRAC_AxleSteerStatus, GTRAC_DriveStatus).  Jitter is
   ``|interval - 20 ms|`` between consecutive frames of one message, p50 / p99 / max over
   all four.  The twin's own figure beside it: each frame's lateness after its scheduled
   time (``Twin.stats()``).
2. **Command-to-response latency.**  Every 0.5 s the front axle command steps by 3 deg
   (at a random phase against the twin's schedule); the latency is the time from that
   command's bus timestamp to the first GTRAC_AxleSteerStatus whose front axle angle has
   moved.  By design it is the wait for the next 20 ms status slot (0..20 ms, the
   command acting from the next 1 ms model step) plus the send lateness; the twin's
   reception delay (bus timestamp to the command taken) is given beside it.
3. **Real-time factor.**  The twin's node (:class:`gtrac_id.twin.TwinNode`: the model at
   1 ms steps plus the encoding of every message) run in virtual time over a turn test's
   commands, simulated seconds per wall second; and the RK4 step of the model alone.
4. ``--full-turn NAME``: the whole turn test live (twin, driver, recorder), its log's
   metrics against ``gtrac-id simulate``'s log of the same scenario (``metrics``'s
   :func:`gtrac_id.analysis.metrics.log_metrics`).

Figures depend on the machine's load; the results JSON records the load average.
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


def live_figures(seconds: float, seed: int = 1) -> dict:
    from twin_helpers import speed_cmd, steer_cmd

    ch = f"bench-{uuid.uuid4().hex[:8]}"
    tbus, abus = (can.Bus(interface="virtual", channel=ch) for _ in range(2))
    listener = Listener(ch)
    rng = np.random.default_rng(seed)
    twin = Twin(tbus).start()
    steps: list[tuple[float, float]] = []  # (command bus time, new front angle)
    try:
        time.sleep(0.3)
        start = time.monotonic()
        k, front, next_step = 0, 0.0, 1.0
        while True:
            t_due = k * 0.02
            if t_due > seconds:
                break
            wait = start + t_due - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            new = None
            if t_due >= next_step:
                # a random phase against the twin's schedule: delay this command up to 19 ms
                time.sleep(rng.uniform(0.0, 0.019))
                front = 3.0 if front == 0.0 else 0.0
                new = front
                next_step += 0.5
            cid, data = steer_cmd(k, front)
            abus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=True))
            if new is not None:
                steps.append((time.time(), new))
            cid, data = speed_cmd(k, 0.0)
            abus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=True))
            k += 1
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
    }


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
            "frames": len(frames), "model_step_us": step_s * 1e6, "model_realtime_factor": 0.001 / step_s}


def full_turn(name: str, workdir: Path) -> dict:
    from gtrac_id.model.scenarios import get_scenario
    from gtrac_id.simulation import write_scenario_log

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
    args = ap.parse_args(argv)
    res = {"load_average": os.getloadavg(), "cpus": os.cpu_count()}
    res["realtime"] = realtime_factor()
    print(f"real-time factor: node {res['realtime']['node_realtime_factor']:.1f}x, model step "
          f"{res['realtime']['model_step_us']:.1f} us ({res['realtime']['model_realtime_factor']:.0f}x)", file=sys.stderr)
    res["live"] = live_figures(args.seconds)
    j, c = res["live"]["send_period_jitter_50hz"], res["live"]["command_to_response"]
    print(f"50 Hz send-period jitter: p50 {j['p50_ms']:.3f} ms, p99 {j['p99_ms']:.3f} ms, max {j['max_ms']:.3f} ms "
          f"({j['n']} intervals)", file=sys.stderr)
    print(f"command-to-response: p50 {c['p50_ms']:.1f} ms, p99 {c['p99_ms']:.1f} ms, max {c['max_ms']:.1f} ms "
          f"({c['n']} steps)", file=sys.stderr)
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
