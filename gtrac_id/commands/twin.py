"""``gtrac-id twin``: the built-in model as the tractor's nodes on a live CAN bus."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gtrac_id.argtypes import integer, number
from gtrac_id.commands.bus_options import add_bus_options, check_duration

# The bus, the twin and the model (gtrac_id.twin, gtrac_id.model: CasADi) are imported
# inside the functions that use them, on purpose: importing this module stays cheap (the
# CLI imports only the command that runs; `--help` imports neither: the bus options are
# in gtrac_id.commands.bus_options).


def build_parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Run the built-in tractor model in real time as the G-trac's nodes (engine 0x00, transmission "
        "0x03, steering 0x13, GNSS 0x1C, TECU 0xF0) on a CAN bus: address claims, every status message at its "
        "period, the automation computer's commands with the bus's safety rules (checksum, counter, source "
        "address, 200 ms watchdog).  Ctrl-C (or SIGTERM) stops it cleanly.",
    )
    add_bus_options(p)
    p.add_argument("--params", type=Path, metavar="P.json", help="a gtrac-id/params/1 file (default: the model's defaults)")
    p.add_argument("--rate-hz", type=number(1.0, 100_000.0), default=1000.0, metavar="HZ",
                   help="model steps per second, 1..100000 (default 1000)")
    p.add_argument("--seed", type=integer(0, 2**32 - 1), default=None, help="seed of the sensor noise")
    p.add_argument("--noise", action="store_true", help="add the G-trac's typical sensor noise before quantisation")
    p.add_argument("--model", default=None, choices=("kinematic", "dynamic-linear", "dynamic-lugre"),
                   help="model level (default: the params file's, else dynamic-linear)")
    p.add_argument("--transmission", default=None, choices=("cvt", "stepped"),
                   help="the power-split CVT or the stepped box (default: the params file's, else cvt)")
    p.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE", help="override a parameter (repeatable)")
    p.add_argument("--stop-decel", type=number(above=0.0), default=1.5, metavar="M/S2",
                   help="deceleration of the controlled stop after the command watchdog (default 1.5 m/s^2)")
    p.add_argument("--lead-ms", type=number(0.0, 2.0), default=2.0, metavar="MS",
                   help="build each message this long before it is due, at most 2 ms (default 2)")
    p.add_argument("--spin-ms", type=number(0.0), default=0.2, metavar="MS",
                   help="poll the clock for this last stretch before a deadline (default 0.2)")
    p.add_argument("--realtime-priority", type=integer(1, 99), default=None, metavar="N",
                   help="run the twin's thread under SCHED_FIFO at priority N (needs the permission)")
    p.add_argument("--stats-json", type=Path, metavar="S.json", help="write the twin's counts and timing here at the end")
    return p


def summary_line(stats: dict, why: str) -> str:
    """One line on how a twin run went."""
    acc = sum(stats["commands_accepted"].values())
    rej = stats["commands_rejected"]
    ignored = {k: v for k, v in rej.items() if k not in ("counter sync", "curvature while axle commands")}
    faults = sum(1 for _, e in stats["events"] if e == "fault")
    text = (f"twin: {why} after {stats['run_s']:.1f} s: {stats['frames_sent']} frames sent, {acc} commands accepted, "
            f"{sum(ignored.values())} ignored")
    if ignored:
        text += " (" + ", ".join(f"{k} {v}" for k, v in sorted(ignored.items())) + ")"
    text += f", {faults} watchdog stop{'s' if faults != 1 else ''}; send lateness p99 {stats['lateness_p99_s'] * 1e3:.2f} ms"
    if stats["tx_errors"]:
        text += f", {stats['tx_errors']} frames not sent"
    return text


def run(args: argparse.Namespace) -> int:
    from gtrac_id.model import load_params, parse_fix
    from gtrac_id.sim.logs import with_fixes
    from gtrac_id.twin.bus import describe_bus, open_bus, sigterm_as_interrupt, wait_until
    from gtrac_id.twin.twin import Twin, resolve_params

    check_duration(args.duration)
    if args.stats_json is not None:
        from gtrac_id.outputs import check_not_input

        check_not_input(args.stats_json, [args.params])
    pf = load_params(args.params) if args.params is not None else None
    params, model, transmission = resolve_params(pf, args.model, args.transmission)
    params = with_fixes(params, dict(parse_fix(f) for f in args.fix))
    bus = open_bus(args.interface, args.channel, bitrate=args.bitrate)
    try:
        twin = Twin(bus, params, model=model, transmission=transmission, rate_hz=args.rate_hz, seed=args.seed,
                    noise=args.noise, stop_decel_mps2=args.stop_decel, lead_s=args.lead_ms / 1000.0,
                    spin_s=args.spin_ms / 1000.0, realtime_priority=args.realtime_priority,
                    engine=pf.engine if pf is not None else None)
        with sigterm_as_interrupt():
            twin.start()
            print(f"twin: on {describe_bus(args.interface, args.channel)} as engine 0x00, transmission 0x03, "
                  f"steering 0x13, GNSS 0x1C, TECU 0xF0 ({model}, {args.rate_hz:g} Hz); Ctrl-C stops",
                  file=sys.stderr)
            why = wait_until(twin, args.duration)
            twin.stop(raise_error=False)
        stats = twin.stats()
        if twin.error is not None:
            raise twin.error
        print(summary_line(stats, {"duration": "stopped", "interrupted": "stopped by Ctrl-C"}.get(why, "ended")),
              file=sys.stderr)
        if args.stats_json is not None:
            from gtrac_id.outputs import replace_atomically

            replace_atomically(args.stats_json, json.dumps(stats, indent=1, default=str) + "\n")
    finally:
        bus.shutdown()
    return 0
