"""``gtrac-id export``: fitted parameters into JSON, YAML, URDF, SDF, the twin config or an FMU."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

# The exporters (gtrac_id.export) are imported inside the functions that use them, on
# purpose: importing this module stays cheap (the CLI imports only the command that
# runs; `--help` still imports gtrac_id.export for the targets' help).

TARGET_HELP = {
    "json": "the parameters file as JSON (exact round trip)",
    "yaml": "the parameters file as YAML (exact round trip)",
    "urdf": "a URDF tractor: body mass and inertia, wheels, steering joints with the fitted limits",
    "sdf": "the same as an SDFormat 1.7 model (Gazebo), wheel friction from tyre_friction_coeff",
    "twin": "the config of 'gtrac-id simulate --params' and 'gtrac-id twin --params', resolved",
    "fmu": "an FMI 2.0 co-simulation FMU of the fitted model (pythonfmu; needs Python with casadi to run)",
}


def build_parser(prog: str) -> argparse.ArgumentParser:
    from gtrac_id.export import TARGETS
    from gtrac_id.export.geometry import TractorGeometry

    targets = "\n".join(f"  {name:<5} {TARGET_HELP[name]}" for name in TARGETS)
    p = argparse.ArgumentParser(
        prog=prog,
        description="Export a gtrac-id/params/1 file (the fit's result) to a simulator's format.",
        epilog=f"targets:\n{targets}\n\nA target refuses a file that lacks parameters it needs, naming them, "
        "unless --allow-defaults is given.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("params", type=Path, metavar="PARAMS", help="the parameters file (.json, .yaml or .yml)")
    p.add_argument("--to", required=True, choices=TARGETS, help="the target format")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="OUT", help="the file to write")
    from gtrac_id.argtypes import number

    p.add_argument("--track-m", type=number(above=0.0), default=TractorGeometry.track_m, metavar="M",
                   help=f"urdf/sdf: track width, centre to centre of the tyres (default {TractorGeometry.track_m:g} m, "
                   "a Lintrac 130 class setting; not a model parameter)")
    p.add_argument("--allow-defaults", action="store_true",
                   help="take the model's defaults for parameters the target needs and the file lacks")
    return p


def run(args: argparse.Namespace) -> int:
    from gtrac_id.export import TractorGeometry, export_params

    geometry = TractorGeometry(track_m=args.track_m).check()
    out = export_params(args.params, args.to, args.output, geometry=geometry, allow_defaults=args.allow_defaults)
    print(f"{out}: {args.to} of {args.params}", file=sys.stderr)
    return 0
