"""``gtrac-id fit``: identify the model's parameters from logs (a thin layer over :func:`gtrac_id.ident.fit`)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from gtrac_id.argtypes import integer
from gtrac_id.errors import UsageError
from gtrac_id.fleet.runner import add_runner_arguments, runner_from_args

# The fit's stages (gtrac_id.ident, gtrac_id.model: CasADi) and the log discovery are
# imported inside the functions that use them, on purpose: `gtrac-id fit --help` and the
# CLI's start-up do not pay for them.


def build_parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Fit the built-in model's parameters to CAN logs (CasADi multiple shooting, IPOPT) and write "
        "them with their uncertainty to a gtrac-id/params/1 file. With a manifest, only its 'real' logs are fitted.",
    )
    p.add_argument("paths", nargs="+", metavar="PATH", help="log files or folders (searched recursively)")
    p.add_argument("-o", "--output", type=Path, default=Path("params.json"), metavar="params.json",
                   help="the parameters file to write (default params.json; .yaml/.yml for YAML)")
    p.add_argument("--model", default="dynamic-linear", choices=("kinematic", "dynamic-linear", "dynamic-lugre"),
                   help="model level (default dynamic-linear)")
    p.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE",
                   help="hold a parameter at a value (repeatable); it comes back exactly so, marked fixed")
    p.add_argument("--prior", action="append", default=[], metavar="NAME=MEAN:STD",
                   help="a Gaussian prior on a parameter (repeatable)")
    p.add_argument("--free", action="extend", nargs="+", default=[], metavar="NAME",
                   help="fit only these parameters (default: every parameter the model uses)")
    p.add_argument("--params", type=Path, metavar="P.json", help="start values from a parameters file")
    p.add_argument("--validate", action="extend", nargs="+", default=[], metavar="PATH",
                   help="held-out logs: simulate them with the fitted parameters and report their RMSE")
    p.add_argument("--threads", type=integer(1), default=None, metavar="N",
                   help="threads for the model evaluations (default: the cores; the result is the same)")
    p.add_argument("--hessian", default="gauss-newton", choices=("gauss-newton", "newton", "exact", "limited-memory"),
                   help="IPOPT's Hessian: structured Gauss-Newton (default; dynamic-lugre's vehicle stages add "
                        "the model's curvature, as 'newton' does for every model), CasADi's exact one, or L-BFGS")
    p.add_argument("--covariance", default="robust", choices=("robust", "gauss-newton"),
                   help="parameter covariance: sandwich with a Newey-West window, which widens where the "
                        "residuals are correlated (default), or the Gauss-Newton s^2 (J'WJ)^-1")
    p.add_argument("--stages", default="steering,joint", metavar="LIST",
                   help="stages, comma-separated, of steering,longitudinal,lateral,joint (default steering,joint)")
    p.add_argument("--max-iter", type=integer(1, 100_000), default=100, metavar="N",
                   help="IPOPT iterations per solve (default 100)")
    p.add_argument("--verbose", action="store_true", help="show IPOPT's output")
    p.add_argument("-q", "--quiet", action="store_true", help="no table on stdout")
    add_runner_arguments(p)  # --jobs, --scheduler, --dask, --cache: the reading of the logs
    return p


def _select_logs(paths: list[str]) -> tuple[list[Path], dict | None]:
    """The logs to fit: with a manifest, those of kind 'real' (and those it does not list)."""
    from gtrac_id.can.discover import find_logs
    from gtrac_id.manifest import find_manifest, load_manifest

    logs = find_logs(paths)
    mpath = find_manifest(paths)
    if mpath is None:
        return logs, None
    manifest = load_manifest(mpath)
    chosen = []
    for log in logs:
        entry = manifest.entry_for(log)
        if entry is None or entry.kind == "real":
            chosen.append(log)
    if not chosen:
        raise UsageError("the manifest lists no log of kind 'real' among these", mpath)
    return chosen, {"path": mpath, "true": manifest.true_parameters}


def run(args: argparse.Namespace) -> int:
    from gtrac_id.ident import FitOptions, fit
    from gtrac_id.model.params import load_params

    from gtrac_id.outputs import check_not_input, protect_inputs

    if args.threads is None:
        args.threads = os.cpu_count() or 1
    runner = runner_from_args(args, progress=False if args.quiet else None)
    suffix = args.output.suffix.lower()
    if suffix not in (".json", ".yaml", ".yml"):
        raise UsageError(f"-o must end in .json, .yaml or .yml, not '{args.output.suffix or args.output.name}'", args.output)
    fixed, priors, stages = _constraints(args)
    initial = load_params(args.params).params if args.params is not None else None
    logs, manifest = _select_logs(args.paths)
    validate = []
    if args.validate:
        from gtrac_id.can.discover import find_logs

        validate = find_logs(args.validate)
    inputs = [*logs, *validate, args.params, manifest["path"] if manifest is not None else None]
    side = unconverged_path(args.output)
    for out in (args.output, side):  # never over a log or a start file: one line, before the fit
        check_not_input(out, inputs)
    options = FitOptions(model=args.model, initial=initial, fixed=fixed, priors=priors,
                         free=tuple(args.free) or None, stages=stages, hessian=args.hessian, max_iter=args.max_iter,
                         covariance=args.covariance,
                         jobs=runner.jobs, runner=runner, threads=args.threads, verbose=args.verbose)
    result = fit(logs, options, validate_on=validate)
    # The rule: only a result whose every value comes from a converged solve is written
    # under the requested name; otherwise it goes to params.unconverged.json beside it
    # (each parameter's status says which values are start values), the requested file
    # is left as it was, and the exit status is 1.
    dest = args.output if result.converged else side
    with protect_inputs(inputs):
        result.save(dest)
    for w in result.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if not args.quiet:
        _print_result(result, manifest)
    return _final_line(result, args.output, side)


def _constraints(args: argparse.Namespace) -> tuple[dict, dict, tuple[str, ...]]:
    """``--fix``, ``--prior`` and ``--stages`` parsed, and ``--free`` checked: (fixed, priors, stages)."""
    from gtrac_id.model.params import PARAM_INFO, parse_fix, parse_prior

    fixed = dict(parse_fix(f) for f in args.fix)
    priors = {}
    for text in args.prior:
        name, mean, std = parse_prior(text)
        priors[name] = (mean, std)
    for name in args.free:
        if name not in PARAM_INFO:
            raise UsageError(f"--free: unknown parameter '{name}'")
    stages = tuple(s.strip() for s in args.stages.split(",") if s.strip())
    for s in stages:
        if s not in ("steering", "longitudinal", "lateral", "joint"):
            raise UsageError(f"--stages: unknown stage '{s}' (expected steering, longitudinal, lateral, joint)")
    return fixed, priors, stages


def _print_result(result, manifest: dict | None) -> None:
    """The result's table on stdout, against the manifest's true parameters, and the validation's RMSE."""
    from gtrac_id.model.params import PARAM_INFO

    print(result.table())
    if manifest is not None and manifest["true"]:
        print(f"\nagainst the true parameters of {manifest['path']}:")
        for name, true in manifest["true"].items():
            if name in PARAM_INFO:
                v, s = getattr(result.params, name), result.std.get(name)
                z = "" if not s else f"  ({(v - true) / s:+.1f} std)"
                print(f"  {name:<38} {v:>12.6g} true {true:>12.6g}  {100 * (v - true) / true:+7.2f} %{z}")
    if result.validation:
        print("\nvalidation (simulated with the fitted parameters, RMSE):")
        for log, v in result.validation.items():
            print(f"  {log}: " + ", ".join(f"{k} {x:.3g}" for k, x in v["rmse"].items()))


def _final_line(result, output: Path, side: Path) -> int:
    """The last line on stderr and the exit status: 0, or 1 for a fit that did not converge."""
    sv = result.solver
    if not result.converged:
        names = result.unconverged
        print(f"error: {output}: the fit did not converge ({len(names)} parameter"
              f"{'s' if len(names) != 1 else ''} not converged: {', '.join(names)}); {output} is left as it "
              f"was, the unconverged result is in {side}", file=sys.stderr)
        return 1
    state = "" if sv.get("converged", True) else "; a refinement did not converge and was discarded: every value " \
        "comes from a converged stage (see the warnings)"
    print(f"{output}: {len(result.logs)} logs, {sv['iterations']} iterations, {sv['seconds']:.1f} s{state}",
          file=sys.stderr)
    return 0


def unconverged_path(output: Path) -> Path:
    """Where a fit that did not converge is written instead of ``output``:
    ``params.json`` -> ``params.unconverged.json``."""
    return output.with_name(f"{output.stem}.unconverged{output.suffix}")
