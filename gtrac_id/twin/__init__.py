"""The twin on a live CAN bus: the tractor's nodes, a scenario driver and a recorder.

- :class:`Twin` (:mod:`gtrac_id.twin.twin`): the built-in model as the tractor's nodes
  on any python-can bus, in real time, with the safety rules of the bus
  (:mod:`gtrac_id.twin.commands`) and address claiming (:mod:`gtrac_id.twin.claims`);
  :class:`TwinNode` (:mod:`gtrac_id.twin.node`) is its clock-free core.
- :class:`Driver` (:mod:`gtrac_id.twin.driver`): a scenario played as the automation
  computer; :func:`steer_command` / :func:`speed_command` make single commands for a
  harness of one's own.
- :class:`Recorder` (:mod:`gtrac_id.twin.recorder`): the bus written to a log.
"""

from __future__ import annotations

from gtrac_id.twin.bus import open_bus
from gtrac_id.twin.driver import Driver, speed_command, steer_command
from gtrac_id.twin.node import TwinNode
from gtrac_id.twin.recorder import Recorder
from gtrac_id.twin.twin import Twin

__all__ = ["Twin", "TwinNode", "Driver", "Recorder", "open_bus", "steer_command", "speed_command"]
