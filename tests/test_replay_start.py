"""A replayed twin starts in the state the real log starts in: engine speed and altitude.

A noisy radar shows a few mm/s at standstill; the twin must still start at the log's
idle engine speed (EEC1), not at rated speed, and at the receiver's altitude.
"""

from __future__ import annotations

import numpy as np

import gtrac_id
from gtrac_id.model.scenarios import get_scenario
from gtrac_id.sim.logs import replay_commands, write_replay_log, write_scenario_log


def test_replay_starts_at_the_logged_engine_speed_and_altitude(tmp_path):
    real = tmp_path / "real.log"
    write_scenario_log(real, get_scenario("acceleration"), seed=7, noise=True)
    _, start = replay_commands(real)
    assert 500.0 < start["engine_speed_rpm"] < 1200.0  # idle, as EEC1 shows it
    twin = tmp_path / "twin.log"
    write_replay_log(twin, real)
    r, rs = gtrac_id.decode(real)
    t, ts = gtrac_id.decode(twin)
    first_real = r.engine_speed_rpm.dropna().to_numpy()[:5]
    first_twin = t.engine_speed_rpm.dropna().to_numpy()[:5]
    assert np.abs(first_twin - first_real).max() < 30.0
    assert abs(ts["local_frame"]["height0_m"] - rs["local_frame"]["height0_m"]) < 0.01
