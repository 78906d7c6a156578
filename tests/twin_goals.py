"""The twin's goals on replayed logs, shared by the suite's and the foreign tractor's fits."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterable

from gtrac_id.cli import main


def check_replayed_twins(reals: Iterable[Path], params: Path, out: Path, *, table1_floor_deg: float = 0.01,
                         twin_suffix: str = ".log") -> dict[str, int]:
    """Replay each real log's commands with ``params`` (``simulate --replay``), compare
    the twin with the log (``compare``), and assert the goals: each Table 1 mean within
    0.1 % or ``table1_floor_deg``, the turn radius within 0.5 % or 2 cm, the time to 90 %
    of top speed within 0.2 s.

    Returns
    -------
    dict of str to int
        How many Table 1 rows, radii and acceleration times were checked.
    """
    checked = {"table1": 0, "radius": 0, "t90": 0}
    for real in reals:
        twin, doc = out / f"{real.name}.twin{twin_suffix}", out / f"{real.name}.json"
        assert main(["simulate", "--params", str(params), "--replay", str(real), "-o", str(twin)]) == 0
        assert main(["compare", str(real), str(twin), "--no-manifest", "--json", str(doc)]) == 0
        for c in json.loads(doc.read_text())["comparisons"]:
            for row in c["table1"]:
                tol = max(1e-3 * abs(row["real_mean_deg"]), table1_floor_deg)
                assert abs(row["difference_deg"]) <= tol, (real.name, row)
                checked["table1"] += 1
            radius = c["figures"].get("turn_radius_m") or {}
            if radius.get("real") is not None:
                assert abs(radius["difference"]) <= max(0.005 * radius["real"], 0.02), (real.name, radius)
                checked["radius"] += 1
            r90, t90 = c["real"].get("time_to_90pct_top_speed_s"), c["twin"].get("time_to_90pct_top_speed_s")
            if r90 is not None and t90 is not None:
                assert abs(t90 - r90) <= 0.2, (real.name, r90, t90)
                checked["t90"] += 1
    return checked
