"""``gtrac-id record``: write a live CAN bus to a log file."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gtrac_id.commands.bus_options import add_bus_options, check_duration

# The bus and the recorder (gtrac_id.twin) are imported inside the functions that use
# them, on purpose: importing this module stays cheap (the CLI imports only the command
# that runs; `--help` imports neither: the bus options are
# in gtrac_id.commands.bus_options).


def build_parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Record every frame of a CAN bus to a log the decoder reads: .log (candump), .asc, .blf "
        "(python-can's writers) or .mcap (gtrac-id's raw-frame MCAP).  Ctrl-C (or SIGTERM, or --duration) ends "
        "the recording and closes the file.",
    )
    add_bus_options(p)
    p.add_argument("-o", "--output", type=Path, required=True, metavar="OUT", help="the log to write")
    return p


def run(args: argparse.Namespace) -> int:
    from gtrac_id.twin.bus import describe_bus, open_bus, sigterm_as_interrupt, wait_until
    from gtrac_id.twin.recorder import Recorder

    check_duration(args.duration)
    bus = open_bus(args.interface, args.channel, bitrate=args.bitrate)
    try:
        rec = Recorder(bus, args.output, duration_s=args.duration)
        with sigterm_as_interrupt():
            rec.start()
            print(f"record: {describe_bus(args.interface, args.channel)} to {args.output}; Ctrl-C stops",
                  file=sys.stderr)
            why = wait_until(rec, None)
            rec.stop(raise_error=False)
        if rec.error is not None:
            raise rec.error
        how = {"interrupted": "stopped by Ctrl-C", "done": "done"}[why]
        print(f"record: {args.output}: {rec.frames} frames in {rec.now():.1f} s ({how})", file=sys.stderr)
    finally:
        bus.shutdown()
    return 0
