"""The options of the live commands (``twin``, ``drive``, ``record``), in one place.

Apart from :mod:`gtrac_id.twin` on purpose: ``gtrac-id twin --help`` must not import
python-can (whose import of its MF4 reader loads asammdf and pandas: 1.5 s here).
"""

from __future__ import annotations

import argparse

from gtrac_id.argtypes import integer, number
from gtrac_id.errors import UsageError

__all__ = ["add_bus_options", "check_duration"]


def add_bus_options(parser: argparse.ArgumentParser, *, interface_required: bool = True) -> None:
    """The options every live command takes: --interface, --channel, --bitrate, --duration."""
    parser.add_argument("--interface", required=interface_required, metavar="NAME",
                        help="python-can interface: socketcan, virtual, pcan, kvaser, vector, ... "
                             "(virtual works only inside one process)")
    parser.add_argument("--channel", required=True, metavar="NAME",
                        help="the interface's channel: vcan0, can0, PCAN_USBBUS1, any name for virtual")
    parser.add_argument("--bitrate", type=integer(1), default=None, metavar="BIT/S",
                        help="bitrate for interfaces that set it (pcan, kvaser, ...; socketcan's is set by the system)")
    parser.add_argument("--duration", type=number(above=0.0), default=None, metavar="S",
                        help="stop after this many seconds")


def check_duration(duration: float | None) -> None:
    """--duration must be a positive number of seconds, s."""
    if duration is not None and not duration > 0:
        raise UsageError(f"--duration {duration:g}: must be > 0 seconds")
