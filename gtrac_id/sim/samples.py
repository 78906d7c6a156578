"""The sample log suite of ``logs/``: every scenario as the twin and as a synthetic "real" tractor.

    python -m gtrac_id.sim.samples logs/

writes ``logs/twin/<scenario>.blf`` (the built-in model with its default parameters, no
noise) and ``logs/real/<scenario>.<fmt>`` (the same commands on a tractor whose
parameters differ, :data:`REAL_PARAMS`, with sensor noise and dropped frames, recorded
by a different logger format each: candump, Vector ASC, Vector BLF), and
``logs/manifest.yaml`` naming each log's kind, test, setpoints and, for the "real" ones,
the parameters that made them.  The "real" logs are synthetic stand-ins until real G-trac
logs are published: the manifest and the README say so.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import yaml

from gtrac_id.model.params import Params, save_params
from gtrac_id.model.scenarios import list_scenarios
from gtrac_id.outputs import replace_atomically
from gtrac_id.sim.logs import write_scenario_log

__all__ = ["REAL_PARAMS", "REAL_FORMATS", "write_suite"]

#: The synthetic "real" tractor: each parameter moved off the model's default by an
#: amount an identification must find (mass +6 %, yaw inertia +12 %, cornering
#: stiffnesses -15 % / +10 %, slower and rate-limited actuators, a wider deadband, the
#: centre of gravity 8 cm further back, more rolling resistance).
REAL_PARAMS = {
    "mass_kg": 5300.0,
    "cog_to_front_axle_m": 1.42,
    "cornering_stiffness_front_n_per_rad": 68000.0,
    "cornering_stiffness_rear_n_per_rad": 165000.0,
    "steer_time_constant_front_s": 0.26,
    "steer_time_constant_rear_s": 0.32,
    "steer_rate_limit_front_deg_s": 22.0,
    "steer_rate_limit_rear_deg_s": 16.0,
    "steer_deadband_deg": 0.3,
    "rolling_resistance_coeff": 0.045,
    "cvt_ratio_rate_per_s": 0.008,
}

#: Logger format of each "real" log, cycled over the scenarios (text logs gzipped to keep
#: the suite small).
REAL_FORMATS = (".log.gz", ".asc.gz", ".blf")


def _yaw_inertia(params) -> float:
    return params.yaw_inertia_kgm2 * 1.12


def write_suite(folder: str | Path, *, model: str = "dynamic-linear", seed: int = 2026) -> Path:
    """Write the suite into ``folder``; return the manifest's path."""
    folder = Path(folder)
    default = Params()
    real = dataclasses.replace(default, **REAL_PARAMS, yaw_inertia_kgm2=_yaw_inertia(default))
    (folder / "real").mkdir(parents=True, exist_ok=True)
    (folder / "twin").mkdir(parents=True, exist_ok=True)
    save_params(folder / "real" / "params_used.json", real, model=model)
    entries = []
    for i, sc in enumerate(list_scenarios()):
        sp = {"front_deg": sc.setpoints.front_deg, "rear_deg": sc.setpoints.rear_deg, "speed_mps": sc.setpoints.speed_mps}
        twin = folder / "twin" / f"{sc.name}.blf"
        write_scenario_log(twin, sc, default, model=model)
        entries.append({"log": twin.relative_to(folder).as_posix(), "kind": "twin", "test": sc.name,
                        "test_kind": sc.kind, "setpoints": dict(sp), "params": "model defaults"})
        real_log = folder / "real" / f"{sc.name}{REAL_FORMATS[i % len(REAL_FORMATS)]}"
        write_scenario_log(real_log, sc, real, model=model, seed=seed + i, noise=True, drop_fraction=0.002)
        entries.append({"log": real_log.relative_to(folder).as_posix(), "kind": "real", "test": sc.name,
                        "test_kind": sc.kind, "setpoints": dict(sp), "params": "real/params_used.json",
                        "synthetic": True, "noise": True, "drop_fraction": 0.002, "seed": seed + i})
    manifest = {
        "schema": "gtrac-id/manifest/1",
        "note": "Synthetic stand-ins until real G-trac logs are published: the 'real' logs are the built-in "
        "model with the parameters of real/params_used.json, sensor noise and 0.2 % dropped messages; "
        "the 'twin' logs are the model with its default parameters. Regenerate: python -m gtrac_id.sim.samples logs/",
        "model": model,
        "true_parameters": {k: float(getattr(real, k)) for k in (*REAL_PARAMS, "yaw_inertia_kgm2")},
        "logs": entries,
    }
    path = folder / "manifest.yaml"
    replace_atomically(path, yaml.safe_dump(manifest, sort_keys=False))
    return path


def main(argv: list[str] | None = None) -> None:
    """``python -m gtrac_id.sim.samples [FOLDER]``: write the sample suite (default ``logs``)."""
    parser = argparse.ArgumentParser(prog="python -m gtrac_id.sim.samples",
                                     description="Write the sample log suite: every scenario as the twin and as a "
                                                 "synthetic 'real' tractor, with its manifest.")
    parser.add_argument("folder", nargs="?", default="logs", help="where to write it (default logs)")
    print(write_suite(parser.parse_args(argv).folder))


if __name__ == "__main__":
    main()
