"""``gtrac-id simulate``: run a test scenario on the built-in model and write the whole bus."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gtrac_id.argtypes import integer, number
from gtrac_id.errors import UsageError

# The model and the log writers (gtrac_id.model: CasADi, gtrac_id.sim) are imported
# inside the functions that use them, on purpose: `gtrac-id simulate --help` and the
# CLI's start-up do not pay for them.


def build_parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Simulate a test scenario with the built-in tractor model and write every message of "
        "the G-trac bus to a log (.log candump, .asc, .blf, .mf4, .mcap, .trc, .csv; .gz allowed).",
    )
    p.add_argument("--params", type=Path, metavar="P.json", help="a gtrac-id/params/1 file (default: the model's defaults)")
    p.add_argument("--scenario", metavar="NAME|FILE", help="a built-in scenario (see --list-scenarios) or a YAML/JSON file")
    p.add_argument("--replay", type=Path, metavar="REAL.log",
                   help="drive the model with the commands recorded in this log, from the state it starts in, on its time base")
    p.add_argument("--list-scenarios", action="store_true", help="list the built-in scenarios and exit")
    p.add_argument("-o", "--output", type=Path, metavar="OUT", help="the log to write")
    p.add_argument("--model", default=None, choices=("kinematic", "dynamic-linear", "dynamic-lugre"),
                   help="model level (default: the params file's, else dynamic-linear)")
    p.add_argument("--transmission", choices=("cvt", "stepped"), default=None,
                   help="the power-split CVT or the stepped powershift box (default: the params file's, else cvt)")
    p.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE", help="override a parameter (repeatable)")
    p.add_argument("--seed", type=integer(0, 2**32 - 1), default=None, help="seed of the noise and of dropped frames")
    p.add_argument("--noise", action="store_true", help="add sensor noise (typical of the G-trac's sensors) before quantisation")
    p.add_argument("--drop-fraction", type=number(0.0, below=1.0), default=0.0, metavar="F",
                   help="drop this fraction of messages at random (0 <= F < 1)")
    return p


def run(args: argparse.Namespace) -> int:
    from gtrac_id.model.scenarios import list_scenarios, resolve_scenario

    if args.list_scenarios:
        for sc in list_scenarios():
            print(f"{sc.name:<16} {sc.kind:<16} {sc.duration_s:7.1f} s  {sc.description}")
        return 0
    if bool(args.scenario) == bool(args.replay):
        raise UsageError("give either --scenario NAME or --replay LOG (or --list-scenarios)")
    if args.output is None:
        raise UsageError("give -o OUT, the log to write")
    if not 0.0 <= args.drop_fraction < 1.0:
        raise UsageError(f"--drop-fraction {args.drop_fraction}: must be in [0, 1)")
    from gtrac_id.model import Params, load_params, parse_fix
    from gtrac_id.outputs import check_not_input
    from gtrac_id.sim.logs import with_fixes, write_replay_log, write_scenario_log

    # never over an input (the replayed log, the parameters, a scenario file): one line, first
    check_not_input(args.output, [args.replay, args.params, args.scenario])

    model, transmission, engine = args.model, args.transmission, None
    if args.params is not None:
        pf = load_params(args.params)
        params = pf.params
        model = model or pf.model
        transmission = transmission or pf.transmission
        engine = pf.engine  # an engine identified from logs, if the file has one
    else:
        params = Params()
    transmission = transmission or "cvt"
    params = with_fixes(params, dict(parse_fix(f) for f in args.fix))
    if args.replay is not None:
        info = write_replay_log(
            args.output, args.replay, params, model=model or "dynamic-linear", seed=args.seed, noise=args.noise,
            transmission=transmission, engine=engine,
        )
        print(f"{info['log']}: {info['scenario']}, {info['duration_s']:.1f} s, {info['frames']} frames ({info['model']})",
              file=sys.stderr)
        return 0
    scenario = resolve_scenario(args.scenario)
    info = write_scenario_log(
        args.output,
        scenario,
        params,
        model=model or "dynamic-linear",
        seed=args.seed,
        noise=args.noise,
        drop_fraction=args.drop_fraction,
        transmission=transmission,
        engine=engine,
    )
    print(f"{info['log']}: {info['scenario']}, {info['duration_s']:.1f} s, {info['frames']} frames ({info['model']})",
          file=sys.stderr)
    return 0
