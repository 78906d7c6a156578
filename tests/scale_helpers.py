"""Small synthetic logs for the scale, cache, dataset and MCAP tests (fast: no model)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from gtrac_id.geo import LocalFrame
from gtrac_id.can.dbc import load_database
from gtrac_id.bus.encode_channels import default_node_names, encode_run
from gtrac_id.can.io import write_log
from gtrac_id.sim.synthetic import EPOCH_START_S, SyntheticDrive, synthetic_run

DRIVE = SyntheticDrive(duration_s=20.0, setpoint_period_s=5.0)
TECU = 0xF0


def write_synthetic(path: Path, *, duration_s: float = 20.0, start_s: float = EPOCH_START_S,
                    speed_mps: float = 2.0, tecu_name: int | None = None) -> Path:
    """A log of the synthetic drive (every message of the bus) in the format of its suffix.

    ``tecu_name`` replaces the NAME the tractor ECU (0xF0) claims: another vehicle.
    """
    drive = replace(DRIVE, duration_s=duration_s, speed_mps=speed_mps, start_s=start_s)
    names = default_node_names()
    if tecu_name is not None:
        names[TECU] = tecu_name
    origin = LocalFrame(drive.lat0_deg, drive.lon0_deg, drive.height_m)
    frames = encode_run(load_database(), synthetic_run(drive), start_s=start_s, origin=origin, names=names)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_log(path, [frames])
    return path


def tecu_name_hex(name: int | None = None) -> str:
    """The 16-digit hex NAME the summary's node table shows for the tractor ECU."""
    return f"{default_node_names()[TECU] if name is None else name:016X}"
