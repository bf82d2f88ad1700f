"""The rig file (docs/rig.md) and the checked plan of a run, both read once at the door.

Beyond the binding keys (docs/file-formats.md) a rig file may hold ``[coil] file`` (a COIL.toml written by
``mcr-opt coil-fit``, relative to the rig file, instead of inline ``mT_per_A`` and
``offset_mT``), ``options`` tables for a protocol class, ``[inserter]
max_increment_mm`` and a ``[readback]`` table; see docs/rig.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import Section, check_array, check_number, read_json, read_toml
from .coil import CoilModel, read_coil_file, read_coil_table
from .protocols import Inserter, Supply, Tracker, format_current, protocol_class

AXES = ("x", "y", "z")
# A nanotesla of slack, so that a field written exactly at the limit (0.03 T against
# 30 mT) is not refused for its last floating-point bit.
_FIELD_SLACK_mT = 1e-6


@dataclass(frozen=True)
class DeviceConfig:
    name: str  # "x", "y", "z" or "inserter"
    port: str  # any pyserial URL
    baudrate: int
    protocol: type  # a Supply or Inserter subclass
    options: dict = field(default_factory=dict)


@dataclass(frozen=True)
class RigConfig:
    file: str
    coil: CoilModel
    coil_file: str | None  # the COIL.toml it came from, if any
    max_current_A: np.ndarray  # (3,) per supply
    max_field_mT: np.ndarray  # (3,) per axis
    supplies: tuple[DeviceConfig, ...]  # x, y, z
    inserter: DeviceConfig
    steps_per_mm: float
    max_increment_mm: float | None
    rate_hz: float
    reply_timeout_s: float
    readback: bool
    readback_tolerance_A: float | None
    tracker: DeviceConfig | None = None  # [tracker] (docs/file-formats.md, points-v1), optional
    max_correction_step_mT: float = 2.0  # [closed_loop]: largest change of the correction per row
    correction_deadline: float = 0.5  # [closed_loop]: fraction of the period a correction may take

    @property
    def devices(self) -> tuple[DeviceConfig, ...]:
        """Every device of the rig, in the order the runner opens them."""
        return (*self.supplies, self.inserter) + ((self.tracker,) if self.tracker else ())


@dataclass(frozen=True)
class Row:
    """One checked schedule row: what the loop sends at ``index / rate_hz``."""

    index: int
    insertion_m: float
    field_T: tuple[float, float, float]
    currents_A: tuple[float, float, float]
    steps: int


def _per_axis(sec: Section, name: str, default) -> np.ndarray:
    """A positive limit given as one number or one per axis."""
    value = sec.raw(name, default)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value] * 3
    arr = check_array(value, sec.file, sec.key(name), (3,))
    if np.any(arr <= 0):
        raise sec.error(name, "must be > 0")
    return arr


def _device(sec: Section, name: str, kind: type, default_protocol: str, default_baud: int) -> DeviceConfig:
    port = sec.string("port", required=True)
    if not port.strip():
        raise sec.error("port", "must not be empty")
    baudrate = sec.number("baudrate", default_baud, integer=True, min=1)
    cls = protocol_class(kind, sec.string("protocol", default_protocol), sec.file, sec.key("protocol"))
    options = sec.raw("options", default={})
    if not isinstance(options, dict):
        raise sec.error("options", "must be a table")
    for key in options:
        if key not in cls.option_keys:
            allowed = ", ".join(cls.option_keys) or "none"
            raise InputError(sec.file, sec.key(f"options.{key}"),
                             f"unknown option for protocol {cls.protocol!r} (allowed: {allowed})")
    check = getattr(cls, "check_options", None)  # a protocol that checks its own options (the camera)
    if check is not None:
        options = check(dict(options), sec.file, sec.key("options"))
    return DeviceConfig(name, port, baudrate, cls, dict(options))


def read_rig(path) -> RigConfig:
    """Read and check a rig file; every error names the file and key."""
    path = Path(path)
    top = Section(path, read_toml(path))

    coil_sec = top.sub("coil", required=True)
    coil_file = None
    if coil_sec.has("file"):
        for clash in ("mT_per_A", "offset_mT"):
            if coil_sec.has(clash):
                raise coil_sec.error(clash, "give either coil.file or inline mT_per_A/offset_mT, not both")
        coil_file = str(path.parent / coil_sec.string("file"))
        coil = read_coil_file(coil_file)
    else:
        coil = read_coil_table(coil_sec)
    max_current = _per_axis(coil_sec, "max_current_A", ...)
    max_field = _per_axis(coil_sec, "max_field_mT", ...)
    coil_sec.finish()

    sup_sec = top.sub("supplies", required=True)
    supplies = []
    for axis in AXES:
        s = sup_sec.sub(axis, required=True)
        supplies.append(_device(s, axis, Supply, "scpi", 9600))
        s.finish()
    sup_sec.finish()

    ins = top.sub("inserter", required=True)
    inserter = _device(ins, "inserter", Inserter, "ustepper-gcode", 115200)
    steps_per_mm = ins.number("steps_per_mm", required=True, min=0, min_exclusive=True)
    max_inc = ins.raw("max_increment_mm", default=None)
    if max_inc is not None:
        max_inc = check_number(max_inc, path, ins.key("max_increment_mm"), min=0, min_exclusive=True)
    ins.finish()

    timing = top.sub("timing")
    rate_hz = timing.number("rate_hz", 2.0, min=0, min_exclusive=True, max=1000)
    timeout = timing.number("reply_timeout_s", 1.0, min=0, min_exclusive=True, max=60)
    timing.finish()

    tracker = None
    if top.has("tracker"):
        tr = top.sub("tracker", required=True)
        tracker = _device(tr, "tracker", Tracker, "points-v1", 115200)
        tr.finish()
    cl = top.sub("closed_loop")
    max_step = cl.number("max_correction_step_mT", 2.0, min=0, min_exclusive=True, max=30)
    deadline = cl.number("deadline_fraction", 0.5, min=0, min_exclusive=True, max=0.9)
    cl.finish()

    rb = top.sub("readback")
    readback = rb.boolean("enabled", False)
    tol = rb.raw("tolerance_A", default=None)
    if tol is not None:
        tol = check_number(tol, path, rb.key("tolerance_A"), min=0)
    rb.finish()
    top.finish()

    return RigConfig(file=str(path), coil=coil, coil_file=coil_file, max_current_A=max_current,
                     max_field_mT=max_field, supplies=tuple(supplies), inserter=inserter,
                     steps_per_mm=steps_per_mm, max_increment_mm=max_inc, rate_hz=rate_hz,
                     reply_timeout_s=timeout, readback=readback, readback_tolerance_A=tol,
                     tracker=tracker, max_correction_step_mT=max_step, correction_deadline=deadline)


def check_currents(currents, rig: RigConfig) -> str | None:
    """Why ``currents`` may not be sent (as they will be formatted), or None if they may."""
    for axis, amps, limit in zip(AXES, currents, rig.max_current_A):
        sent = float(format_current(float(amps)))  # the value the supply will receive
        if not np.isfinite(amps) or abs(sent) > limit:
            return f"needs I_{axis} = {amps:.4g} A, beyond max_current_A {limit:g} A of {rig.file}"
    return None


def _insertion_bounds(obj: dict, file: str) -> tuple[float, float]:
    """(robot length, problem increment) [m] that bound a schedule's insertion.

    The robot's length is ``robot.n_links * robot.link_length_m`` (docs/file-formats.md: both
    required); the increment is ``insertion.increment_m`` as ``solve`` writes it, or the
    default of 1 mm for a solution without that (added) key.
    """
    robot = obj.get("robot")
    if not isinstance(robot, dict):
        raise InputError(file, "robot", "is required (n_links and link_length_m bound the insertion)")
    n = check_number(robot.get("n_links"), file, "robot.n_links", integer=True, min=1)
    l = check_number(robot.get("link_length_m"), file, "robot.link_length_m", min=0, min_exclusive=True)
    increment = 1e-3
    ins = obj.get("insertion")
    if ins is not None:
        if not isinstance(ins, dict):
            raise InputError(file, "insertion", "must be an object with increment_m")
        if "increment_m" in ins:
            increment = check_number(ins["increment_m"], file, "insertion.increment_m", min=0,
                                     min_exclusive=True)
    return n * l, increment


def read_schedule(solution_path, rig: RigConfig) -> tuple[Row, ...]:
    """Read a solution's ``schedule`` and check every row against the robot and the rig.

    Reads ``format``, ``version``, ``robot.n_links``/``link_length_m``, the optional
    ``insertion.increment_m`` and ``schedule``; other keys are ignored. Refused (exit 2,
    before any port opens): a non-finite value; an insertion beyond the robot's length;
    an insertion that goes backwards; an increment beyond the problem's increment (or
    the rig's ``max_increment_mm``); a field or current beyond the coil limits.
    Steps are rounded on the cumulative insertion, so that rounding never accumulates
    (per row this is ``round(steps_per_mm * increment_mm)`` whenever that is whole).
    """
    file = str(solution_path)
    obj = read_json(solution_path, "mcr-opt/solution", 1)
    length_m, increment_m = _insertion_bounds(obj, file)
    schedule = obj.get("schedule")
    if not isinstance(schedule, list) or not schedule:
        raise InputError(file, "schedule", "must be a non-empty list of rows")
    rows = []
    position_steps = 0
    previous_m = 0.0
    # Slack of a nanometre for the floating-point sums that built the schedule.
    eps_m = 1e-9
    for r, item in enumerate(schedule):
        key = f"schedule[{r}]"
        if not isinstance(item, dict):
            raise InputError(file, key, "must be an object with insertion_m and field_T")
        for name in ("insertion_m", "field_T"):
            if name not in item:
                raise InputError(file, f"{key}.{name}", "is required")
        insertion = check_number(item["insertion_m"], file, f"{key}.insertion_m", min=0)
        if insertion > length_m + eps_m:
            raise InputError(file, f"{key}.insertion_m",
                             f"{insertion * 1e3:.6g} mm is beyond the robot's length {length_m * 1e3:.6g} mm "
                             "(robot.n_links x robot.link_length_m)")
        increment_mm = (insertion - previous_m) * 1e3
        if increment_mm < -eps_m * 1e3:
            raise InputError(file, f"{key}.insertion_m",
                             f"goes backwards ({previous_m * 1e3:.6g} -> {insertion * 1e3:.6g} mm); "
                             "the runner only inserts")
        if increment_mm > increment_m * 1e3 + eps_m * 1e3:
            raise InputError(file, f"{key}.insertion_m",
                             f"increment {increment_mm:.6g} mm is beyond the problem's increment "
                             f"{increment_m * 1e3:.6g} mm (insertion.increment_m)")
        if rig.max_increment_mm is not None and abs(increment_mm) > rig.max_increment_mm + 1e-9:
            raise InputError(file, f"{key}.insertion_m",
                             f"increment {increment_mm:.4g} mm is beyond max_increment_mm "
                             f"{rig.max_increment_mm:g} of {rig.file}")
        field_T = check_array(item["field_T"], file, f"{key}.field_T", (3,))
        field_mT = field_T * 1e3
        why = check_field(field_mT, rig)
        if why:
            k, message = why
            raise InputError(file, f"{key}.field_T[{k}]", message)
        currents = rig.coil.currents_A(field_mT)
        why = check_currents(currents, rig)
        if why:
            raise InputError(file, f"{key}.field_T", why)
        target = round(rig.steps_per_mm * insertion * 1e3)
        rows.append(Row(r, insertion, tuple(field_T.tolist()), tuple(float(c) for c in currents),
                        int(target - position_steps)))
        position_steps, previous_m = target, insertion
    return tuple(rows)


def check_field(field_mT, rig: RigConfig) -> tuple[int, str] | None:
    """(axis index, why) if a field component [mT] is beyond ``max_field_mT``, else None."""
    for k, axis in enumerate(AXES):
        value = float(field_mT[k])
        if not np.isfinite(value) or abs(value) > rig.max_field_mT[k] + _FIELD_SLACK_mT:
            return k, (f"B_{axis} = {value:.4g} mT is beyond max_field_mT "
                       f"{rig.max_field_mT[k]:g} of {rig.file}")
    return None
