"""Decoded x_m/y_m: the local frame's height is the receiver's altitude (PGN 129029).

A frame at height 0 under a tractor at 520 m makes every distance 8e-5 short (0.24 m
over 3 km); the test encodes a fix 3.2 km from the first one and decodes it back.
"""

from __future__ import annotations

import numpy as np
import pytest

import gtrac_id
from gtrac_id.geo import LocalFrame
from gtrac_id.can.dbc import load_database
from gtrac_id.bus.encode_channels import encode_run
from gtrac_id.can.io import write_log


@pytest.mark.parametrize("rate_hz", [None, 2.0])
def test_far_fixes_decode_to_their_local_position_within_a_millimetre(tmp_path, rate_hz):
    t = np.arange(0.0, 20.0, 0.001)
    far = t >= 10.0
    run = {"time_s": t, "x_m": np.where(far, 3000.0, 0.0), "y_m": np.where(far, -1000.0, 0.0)}
    origin = LocalFrame(47.47, 11.99, 520.0)
    frames = encode_run(load_database(), run, origin=origin, messages=[129029, 129025, 65267])
    log = tmp_path / "far.log"
    write_log(log, frames)
    table, summary = gtrac_id.decode(log, rate_hz=rate_hz)
    assert summary["local_frame"]["height0_m"] == pytest.approx(520.0, abs=1e-3)
    late = table[table.time_s > table.time_s.min() + 11.0].dropna(subset=["x_m"])
    assert len(late) > 10
    assert np.abs(late.x_m - 3000.0).max() < 1e-3
    assert np.abs(late.y_m + 1000.0).max() < 1e-3
