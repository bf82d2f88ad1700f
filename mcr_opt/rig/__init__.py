"""The rig: stream a solution's schedule to three coil supplies and an inserter, safely.

Layers, each replaceable on its own (hardware behind an adapter: transport apart from protocol apart from the schedule loop):
:mod:`.transport` (pyserial URL or VISA resource, line framing, timeouts),
:mod:`.protocols` (SCPI supply, uStepper G-code, a registry a lab extends) and
:mod:`.drivers` (Kepco BOP, TDK-Lambda Genesys, polarity relay, Lake Shore teslameters),
:mod:`.drive` (the coil axes: read-back, polarity switching, ramped shutdown),
:mod:`.slew` (the RL slew bound), :mod:`.teslameter` (the field cross-check),
:mod:`.runner` (the schedule loop on absolute deadlines and the shutdown), with
:mod:`.config` reading the rig file and checking the schedule, :mod:`.coil` the coil
model and its fit, :mod:`.instrument_sims` and :mod:`.lab_sims` the simulated instruments.
User documentation: docs/rig.md.
"""

from .coil import CoilModel, fit_coil
from .config import RigConfig, Row, read_rig, read_schedule
from .protocols import Inserter, Supply, register
from .runner import LogFailed, Outcome, Runner, RunLog, dry_run, serial_links
from .transport import BadReply, DeviceLost, DeviceTimeout, RigFault, SerialLink, Stopped, VisaLink

__all__ = ["CoilModel", "fit_coil", "RigConfig", "Row", "read_rig", "read_schedule", "Inserter",
           "Supply", "register", "LogFailed", "Outcome", "Runner", "RunLog", "dry_run", "serial_links",
           "BadReply", "DeviceLost", "DeviceTimeout", "RigFault", "SerialLink", "Stopped", "VisaLink"]
