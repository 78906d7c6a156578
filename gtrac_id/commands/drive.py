"""``gtrac-id drive``: play a test scenario on a CAN bus as the automation computer."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gtrac_id.commands.bus_options import add_bus_options, check_duration

# The bus, the twin and the model are imported inside the functions that use them, on
# purpose: importing this module stays cheap (the CLI imports only the command that
# runs; `--help` imports neither: the bus options are
# in gtrac_id.commands.bus_options).


def build_parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Claim the automation computer's address (0x80) and send a scenario's GTRAC_SteerCommand and "
        "GTRAC_SpeedCommand every 20 ms (and the Guidance System Command every 100 ms), with counters and "
        "checksums, exactly as 'gtrac-id simulate' writes them; to the twin or to a real tractor.",
    )
    add_bus_options(p)
    p.add_argument("--scenario", required=True, metavar="NAME|FILE",
                   help="a built-in scenario (gtrac-id simulate --list-scenarios) or a YAML/JSON file")
    p.add_argument("--record", type=Path, metavar="OUT",
                   help="record the bus while driving, to OUT.log (candump), .asc, .blf or .mcap")
    p.add_argument("--with-twin", action="store_true",
                   help="also run the twin in this process (needed with --interface virtual, which does not "
                        "cross processes)")
    p.add_argument("--params", type=Path, metavar="P.json", help="the twin's parameters, with --with-twin")
    return p


def _second_bus(args):
    from gtrac_id.twin.bus import open_bus

    return open_bus(args.interface, args.channel, bitrate=args.bitrate)


def run(args: argparse.Namespace) -> int:
    from gtrac_id.errors import UsageError
    from gtrac_id.model.scenarios import resolve_scenario
    from gtrac_id.twin.bus import open_bus
    from gtrac_id.twin.driver import Driver

    check_duration(args.duration)
    if args.params is not None and not args.with_twin:
        raise UsageError("--params is the twin's: give it with --with-twin")
    if args.record is not None:
        from gtrac_id.outputs import check_not_input

        check_not_input(args.record, [args.params, args.scenario])  # never over an input: one line
    scenario = resolve_scenario(args.scenario)
    buses, workers = [], []
    try:
        bus = open_bus(args.interface, args.channel, bitrate=args.bitrate)
        buses.append(bus)
        driver = Driver(bus, scenario, duration_s=args.duration)
        _add_workers(args, buses, workers)
        why = _play(driver, workers, scenario.name)
        for w in [driver, *workers]:
            if w.error is not None:
                raise w.error
        _print_outcome(args, scenario, driver, workers, why)
    finally:
        for b in buses:
            b.shutdown()
    return 0


def _add_workers(args: argparse.Namespace, buses: list, workers: list) -> None:
    """The recorder (``--record``) and the twin (``--with-twin``), each on a bus of its own
    (appended to ``buses``, to be shut down by the caller)."""
    from gtrac_id.twin.recorder import Recorder
    from gtrac_id.twin.twin import Twin

    if args.record is not None:
        rbus = _second_bus(args)
        buses.append(rbus)
        workers.append(Recorder(rbus, args.record))
    if args.with_twin:
        tbus = _second_bus(args)
        buses.append(tbus)
        workers.append(Twin(tbus, args.params))


def _play(driver, workers: list, name: str) -> str | None:
    """Start the workers and the driver, wait until the scenario ends (a tqdm bar on a
    terminal), stop them; why the wait ended."""
    from tqdm import tqdm

    from gtrac_id.twin.bus import sigterm_as_interrupt, wait_until

    with sigterm_as_interrupt():
        for w in workers:
            w.start()
        driver.start()
        bar = tqdm(total=round(driver.duration_s, 1), unit="s", desc=name,
                   disable=not sys.stderr.isatty(), bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s")

        def tick() -> None:
            bar.n = round(driver.progress_s, 1)
            bar.refresh()

        why = wait_until(driver, None, on_tick=tick)
        bar.close()
        driver.stop(raise_error=False)
        for w in reversed(workers):
            w.stop(raise_error=False)
    return why


def _print_outcome(args: argparse.Namespace, scenario, driver, workers: list, why: str | None) -> None:
    """The lines on stderr: what was played, the tractor's SteerStates, a fault, the recording."""
    from gtrac_id.twin.bus import describe_bus
    from gtrac_id.twin.claims import CLAIM_HOLD_S

    states = ", ".join(f"{s} at {t - CLAIM_HOLD_S:.2f} s" for t, s in driver.steer_states)
    if driver.finished:
        cut = args.duration is not None and args.duration < scenario.duration_s
        ending = f"played (its first {args.duration:g} s)" if cut else "played"
    else:
        ending = "stopped by Ctrl-C" if why == "interrupted" else "stopped"
    print(f"drive: {scenario.name} {ending} on {describe_bus(args.interface, args.channel)}: "
          f"{driver.sent} commands in {driver.progress_s:.1f} s; tractor SteerState: {states or 'never seen'}",
          file=sys.stderr)
    faults = [t for t, s in driver.steer_states if s == 2]
    if faults:
        print(f"drive: warning: the tractor reported SteerState 2 (fault) at {faults[0] - CLAIM_HOLD_S:.2f} s",
              file=sys.stderr)
    if args.record is not None:
        print(f"drive: {args.record}: {workers[0].frames} frames", file=sys.stderr)
