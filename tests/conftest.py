"""Shared fixtures: where the third-party logs of ../shared/data lie."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import pytest
from hypothesis import settings

REPO = Path(__file__).resolve().parents[1]

# The tests start some hundred short gtrac-id processes; with PYTHONDONTWRITEBYTECODE (set
# in some shells and sandboxes, this one's too) each of them compiles the package again.
# The run caches bytecode (in __pycache__/, ignored by git) as Python does by default.
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
sys.dont_write_bytecode = False

# A run started in the background by a shell without job control (`pytest &` in a script,
# nohup, some CI runners) inherits SIGINT ignored, and Python then installs no
# KeyboardInterrupt handler: the tests of Ctrl-C would see nothing happen (the test of
# the twin's Ctrl-C ran its whole 60 s), and the gtrac-id processes they start would
# inherit it too.  They test what a terminal gives a user: Python's default handler.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# No property test fails for taking long (Hypothesis's default: 200 ms per example): the
# suite depends on no machine's speed.  A test's own @settings keep their other values.
settings.register_profile("gtrac-id", deadline=None)
settings.load_profile("gtrac-id")


def _shared_data_dir() -> Path | None:
    env = os.environ.get("GTRAC_SHARED_DATA")
    candidates = [Path(env)] if env else []
    candidates.append(REPO.parent / "shared" / "data")
    for c in candidates:
        if (c / "README.md").is_file():
            return c
    return None


SHARED_DATA = _shared_data_dir()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The folder of real public CAN logs (../shared/data), or skip the test."""
    if SHARED_DATA is None:
        pytest.skip("../shared/data is absent (a newcomer's clone); CI runs these tests")
    return SHARED_DATA

