"""Work that the tests of a run share across the xdist workers: done once, then read."""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Callable

import pytest
from filelock import FileLock

__all__ = ["made_once"]


def made_once(tmp_path_factory: pytest.TempPathFactory, name: str, make: Callable[[Path], None]) -> Path:
    """A folder that ``make`` fills once per test run, shared by every xdist worker.

    The workers' temporary folders lie side by side in one folder of the run; the first
    worker to take the lock makes the folder there, the others wait and read it (the
    recipe of pytest-xdist's documentation).  A folder without its completion mark (a
    ``make`` that failed) is made again.
    """
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    folder = root / name
    with FileLock(str(root / f"{name}.lock")):
        if not (folder / ".complete").exists():
            shutil.rmtree(folder, ignore_errors=True)
            folder.mkdir()
            make(folder)
            (folder / ".complete").touch()
    return folder
