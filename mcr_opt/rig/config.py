"""The rig file (docs/rig.md) and the checked plan of a run, both read once at the door.

Beyond the binding keys (docs/file-formats.md) a rig file may hold ``[coil] file`` (a COIL.toml written by
``mcr-opt coil-fit``, relative to the rig file, instead of inline ``mT_per_A`` and
``offset_mT``), ``options`` tables for a protocol class, ``[inserter]
max_increment_mm``, a ``[readback]`` table and a ``[visa] backend``; the lab-instrument
keys (``resource``, ``[coil.electrics]``, ``address``, ``[polarity.x]``, ``[teslameter]``)
are in docs/rig.md too.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import Section, check_array, check_number, read_json, read_toml
from ..solution import FORMAT as SOLUTION_FORMAT
from ..solution import VERSION as SOLUTION_VERSION
from ..solution import read_schedule_doc
from . import drivers  # noqa: F401 - registers the lab drivers by name
from . import camera_tracker  # noqa: F401 - registers the "camera" tracker by name
from .coil import CoilModel, read_coil_file, read_coil_table
from .drive import PolarityRelay
from .protocols import Inserter, Supply, Tracker, format_current, protocol_class
from .readings import TrackerPolicy, read_tracker_policy
from .slew import Electrics, plan_row_times, read_electrics
from .teslameter import Teslameter, check_every_axis_seen

AXES = ("x", "y", "z")
# A nanotesla of slack, so that a field written exactly at the limit (0.03 T against
# 30 mT) is not refused for its last floating-point bit.
_FIELD_SLACK_mT = 1e-6
# A polarity relay's switching time when [polarity.x] switch_time_s does not say.
DEFAULT_RELAY_TIME_S = 0.02


@dataclass(frozen=True)
class DeviceConfig:
    name: str  # "x", "y", "z", "inserter", "tracker", "polarity.x", "teslameter"
    port: str | None  # any pyserial URL (None when given as a VISA resource)
    baudrate: int
    protocol: type  # a Supply, Inserter, Tracker, PolarityRelay or Teslameter subclass
    options: dict = field(default_factory=dict)
    resource: str | None = None  # a VISA resource name (exclusive with port)

    @property
    def location(self) -> str:
        """Where the device is: its port, or its VISA resource."""
        return self.port if self.port is not None else self.resource


@dataclass(frozen=True)
class TeslameterConfig:
    device: DeviceConfig
    position_mm: tuple[float, float, float]  # where the probe sits, coil frame
    tolerance_mT: float  # a larger difference from the coil model, two rows in a row, stops the run
    probe_axes: np.ndarray = field(default_factory=lambda: np.eye(3))  # rows: the probe's x, y, z in the coil frame
    field_model: CoilModel | None = None  # [teslameter] field_map: the coil's field at the probe (None: [coil]'s)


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
    tracker_policy: TrackerPolicy = TrackerPolicy()  # [tracker]: plausibility, budget, missing readings
    electrics: Electrics | None = None  # [coil.electrics]: slew limits, compliance, read-back each row
    current_range_A: np.ndarray | None = None  # (3, 2) lowest and highest signed current per supply
    polarity: tuple = (None, None, None)  # [polarity.x]...: the relay of each unipolar axis
    teslameter: TeslameterConfig | None = None
    visa_backend: str = "@py"  # [visa] backend: pyvisa-py, or "FILE.yaml@sim"
    allow_dwell: bool = False  # [timing] allow_dwell: hold a row longer where its change needs it
    inserter_readback: bool = True  # [inserter] position_readback: the position read before each row

    @property
    def devices(self) -> tuple[DeviceConfig, ...]:
        """Every device of the rig, in the order the runner opens them."""
        extras = tuple(d for d in self.polarity if d is not None)
        extras += (self.teslameter.device,) if self.teslameter else ()
        return (*self.supplies, self.inserter) + ((self.tracker,) if self.tracker else ()) + extras


@dataclass(frozen=True)
class Row:
    """One checked schedule row: what the loop sends at ``index / rate_hz``."""

    index: int
    insertion_m: float
    field_T: tuple[float, float, float]
    currents_A: tuple[float, float, float]
    steps: int
    key: str = ""  # the solution key it was read from, e.g. "schedule[3]", for messages
    start_s: float | None = None  # when it goes out, from the first row (None: index / rate_hz)
    duration_s: float | None = None  # how long it holds (None: one period); longer where a dwell was added
    dwell_s: float = 0.0  # the time added beyond one period (docs/rig.md, feasibility)
    dwell_why: str = ""  # what needs it (axis, the time, the physics)

    def start(self, rate_hz: float) -> float:
        return self.index / rate_hz if self.start_s is None else self.start_s

    def duration(self, rate_hz: float) -> float:
        return 1.0 / rate_hz if self.duration_s is None else self.duration_s


def _per_axis(sec: Section, name: str, default) -> np.ndarray:
    """A positive limit given as one number or one per axis."""
    value = sec.raw(name, default)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value] * 3
    arr = check_array(value, sec.file, sec.key(name), (3,))
    if np.any(arr <= 0):
        raise sec.error(name, "must be > 0")
    return arr


VISA_INTERFACES = ("ASRL", "TCPIP", "USB", "GPIB")


def _location(sec: Section) -> tuple[str | None, str | None]:
    """(port, resource): exactly one of ``port`` (a pyserial URL) and ``resource`` (a VISA
    resource name, checked by pyvisa's own parser)."""
    if sec.has("port") and sec.has("resource"):
        raise sec.error("resource", "give either port (raw serial) or resource (VISA), not both")
    if sec.has("resource"):
        resource = sec.string("resource")
        try:
            from pyvisa import rname

            rname.parse_resource_name(resource)
        except ImportError:
            raise sec.error("resource", "needs pyvisa and pyvisa-py (pip install pyvisa pyvisa-py)") from None
        except Exception as exc:  # noqa: BLE001 - pyvisa's parser raises its own kinds
            raise sec.error("resource", f"is not a VISA resource name ({exc})") from None
        if not resource.upper().startswith(VISA_INTERFACES):
            raise sec.error("resource", f"must be an {', '.join(VISA_INTERFACES)} resource, got {resource!r}")
        return None, resource
    port = sec.string("port", required=True)
    if not port.strip():
        raise sec.error("port", "must not be empty")
    return port, None


def _device(sec: Section, name: str, kind: type, default_protocol: str, default_baud: int) -> DeviceConfig:
    port, resource = _location(sec)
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
    options = dict(options)
    address_range = getattr(cls, "address_range", None)
    if address_range is not None:  # a multi-drop protocol: the unit's address on its line
        lo, hi = address_range
        options["address"] = sec.number("address", required=True, integer=True, min=lo, max=hi)
    read = getattr(cls, "read_options", None)  # a protocol that reads its own options (the camera)
    if read is not None:
        options = read(options, sec.file, sec.key("options"))
    return DeviceConfig(name, port, baudrate, cls, options, resource)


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
    electrics = read_electrics(coil_sec.sub("electrics")) if coil_sec.has("electrics") else None
    coil_sec.finish()

    sup_sec = top.sub("supplies", required=True)
    supplies, ranges = [], []
    for k, axis in enumerate(AXES):
        s = sup_sec.sub(axis, required=True)
        dev = _device(s, axis, Supply, "scpi", 9600)
        ranges.append(dev.protocol.check_options(dev.options, float(max_current[k]), path, s.key("").rstrip(".")))
        if electrics is None and getattr(dev.protocol, "needs_electrics", False):
            raise InputError(path, "coil.electrics", f"is required by protocol {dev.protocol.protocol!r} of "
                             f"supplies.{axis} (its compliance_V is the supply's voltage limit; docs/rig.md)")
        supplies.append(dev)
        s.finish()
    sup_sec.finish()

    pol_sec = top.sub("polarity")
    polarity, relay_times = [], [0.0, 0.0, 0.0]
    for axis, dev in zip(AXES, supplies):
        if dev.protocol.bipolar:
            if pol_sec.has(axis):
                raise pol_sec.error(axis, f"supplies.{axis} ({dev.protocol.protocol}) is bipolar: it needs no relay")
            polarity.append(None)
            continue
        if not pol_sec.has(axis):
            raise pol_sec.error(axis, f"is required: supplies.{axis} ({dev.protocol.protocol}) is unipolar, "
                                "its sign comes from a polarity relay")
        p = pol_sec.sub(axis)
        polarity.append(_device(p, f"polarity.{axis}", PolarityRelay, "relay-v1", 9600))
        relay_times[AXES.index(axis)] = p.number("switch_time_s", DEFAULT_RELAY_TIME_S, min=0, max=10)
        p.finish()
    pol_sec.finish()
    if electrics is not None:
        electrics = electrics.resolved([d.protocol.bipolar for d in supplies], relay_times, max_current)

    ins = top.sub("inserter", required=True)
    inserter = _device(ins, "inserter", Inserter, "ustepper-gcode", 115200)
    steps_per_mm = ins.number("steps_per_mm", required=True, min=0, min_exclusive=True)
    inserter_readback = ins.boolean("position_readback", True)
    max_inc = ins.raw("max_increment_mm", default=None)
    if max_inc is not None:
        max_inc = check_number(max_inc, path, ins.key("max_increment_mm"), min=0, min_exclusive=True)
    ins.finish()

    timing = top.sub("timing")
    rate_hz = timing.number("rate_hz", 2.0, min=0, min_exclusive=True, max=1000)
    timeout = timing.number("reply_timeout_s", 1.0, min=0, min_exclusive=True, max=60)
    allow_dwell = timing.boolean("allow_dwell", False)
    timing.finish()

    tracker, tracker_policy = None, TrackerPolicy()
    if top.has("tracker"):
        tr = top.sub("tracker", required=True)
        tracker = _device(tr, "tracker", Tracker, "points-v1", 115200)
        tracker_policy = read_tracker_policy(tr, 1.0 / rate_hz)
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

    teslameter = None
    if top.has("teslameter"):
        ts = top.sub("teslameter", required=True)
        dev = _device(ts, "teslameter", Teslameter, "lakeshore-f71", 9600)
        check = getattr(dev.protocol, "check_options", None)
        if check is not None:
            check(dev.options, path, ts.key("").rstrip("."))
        position = tuple(ts.array("position_mm", (3,), required=True).tolist())
        tolerance = ts.number("tolerance_mT", required=True, min=0, min_exclusive=True)
        axes = ts.array("probe_axes", (3, 3), default=np.eye(3).tolist())
        if not (np.allclose(axes @ axes.T, np.eye(3), atol=1e-3) and np.linalg.det(axes) > 0):
            raise ts.error("probe_axes", "must be a rotation: rows the probe's x, y, z as orthonormal unit vectors "
                                         "in the coil frame, right-handed (to 1e-3)")
        field_model = read_coil_file(path.parent / ts.string("field_map")) if ts.has("field_map") else None
        check_every_axis_seen(field_model or coil, axes, dev.protocol.measured_axes(dev.options), path,
                              ts.key("probe_axes"))
        teslameter = TeslameterConfig(dev, position, tolerance, axes, field_model)
        ts.finish()

    visa = top.sub("visa")
    backend = visa.string("backend", "@py")
    if backend.endswith("@sim") and backend != "@sim":  # a pyvisa-sim file, relative to the rig file
        sim_file = path.parent / backend[:-4]
        if not sim_file.is_file():
            raise visa.error("backend", f"pyvisa-sim file {sim_file} not found")
        backend = f"{sim_file}@sim"
    elif backend not in ("@py", "@sim"):
        raise visa.error("backend", f"must be '@py' (pyvisa-py), '@sim' or 'FILE.yaml@sim', got {backend!r}")
    visa.finish()
    top.finish()

    return RigConfig(file=str(path), coil=coil, coil_file=coil_file, max_current_A=max_current,
                     max_field_mT=max_field, supplies=tuple(supplies), inserter=inserter,
                     steps_per_mm=steps_per_mm, max_increment_mm=max_inc, rate_hz=rate_hz,
                     reply_timeout_s=timeout,
                     # with electrics every row is read back (settled, before the next row's currents)
                     readback=readback and electrics is None, readback_tolerance_A=tol,
                     tracker=tracker, max_correction_step_mT=max_step, correction_deadline=deadline,
                     electrics=electrics, current_range_A=np.array(ranges, dtype=float),
                     polarity=tuple(polarity), teslameter=teslameter, visa_backend=backend,
                     tracker_policy=tracker_policy, allow_dwell=allow_dwell,
                     inserter_readback=inserter_readback)


def check_currents(currents, rig: RigConfig) -> str | None:
    """Why ``currents`` may not be sent (as they will be formatted), or None if they may."""
    for k, (axis, amps, limit) in enumerate(zip(AXES, currents, rig.max_current_A)):
        sent = float(format_current(float(amps)))  # the value the supply will receive
        if not np.isfinite(amps) or abs(sent) > limit:
            return f"needs I_{axis} = {amps:.4g} A, beyond max_current_A {limit:g} A of {rig.file}"
        if rig.current_range_A is not None:
            lo, hi = rig.current_range_A[k]
            if not lo <= sent <= hi:
                return (f"needs I_{axis} = {amps:.4g} A, outside the supply's limits {lo:g} .. {hi:g} A "
                        f"(supplies.{axis}.options of {rig.file})")
    return None


def read_schedule(solution_path, rig: RigConfig, retract: bool = False, document: dict | None = None) -> tuple[Row, ...]:
    """Read a solution's ``schedule`` and check every row against the robot and the rig.

    Reads ``format``, ``version``, ``robot.n_links``/``link_length_m``, the optional
    ``insertion.increment_m`` and ``schedule`` (through :func:`mcr_opt.solution.read_schedule_doc`,
    the one reader of the format); other keys are ignored. Refused (exit 2,
    before any port opens): a non-finite value; an insertion beyond the robot's length;
    an insertion that goes backwards; an increment beyond the problem's increment (or
    the rig's ``max_increment_mm``); a field or current beyond the coil limits (and the
    supplies' per-sign limits); with ``[coil.electrics]``, a current change beyond the
    feasibility of every row with the supplies' real behaviour (rise, L/R decay, relay
    switches; :func:`mcr_opt.rig.slew.plan_row_times`), a row that needs more than its
    period refused, or held longer with ``[timing] allow_dwell``.
    Steps are rounded on the cumulative insertion, so that rounding never accumulates
    (per row this is ``round(steps_per_mm * increment_mm)`` whenever that is whole).

    ``retract``: the solution's ``retraction.schedule`` follows (docs/rig.md, "Retraction"),
    its rows checked the same way except that each withdraws (never goes out), by at most
    the increment; the slew bound holds across the whole run. ``document``: the file's
    JSON object when the caller has read it already (one parse per command).
    """
    file = str(solution_path)
    if document is None:
        document = read_json(solution_path, SOLUTION_FORMAT, SOLUTION_VERSION)
    sched = read_schedule_doc(document, file)
    rows = _checked_rows(sched.rows, "schedule", file, rig, sched.increment_m)
    if retract:
        if sched.retraction is None:
            raise InputError(file, "retraction", "is absent: design one with `mcr-opt solve --retract` "
                             "(docs/rig.md, Retraction)")
        rows += _checked_rows(sched.retraction, "retraction.schedule", file, rig, sched.increment_m,
                              after=rows[-1])
    if rig.electrics is not None:
        relays = [dev is not None for dev in rig.polarity]
        timing = plan_row_times(rows, rig.electrics, rig.rate_hz, relays, rig.allow_dwell, file, rig.file)
        period = 1.0 / rig.rate_hz
        why = {d["row"]: f"{d['axis']}: needs {d['needs_s']:.4g} s, {d['why']}" for d in timing.dwell}
        rows = [replace(r, start_s=t, duration_s=d, dwell_s=round(max(0.0, d - period), 9), dwell_why=why.get(r.index, ""))
                for r, t, d in zip(rows, timing.start_s, timing.duration_s)]
    rows = tuple(rows)
    return rows


def _checked_rows(items: list, name: str, file: str, rig: RigConfig, increment_m: float,
                  after: Row | None = None) -> list[Row]:
    """``items`` ([(insertion_m, field_T)] of the solution's list ``name``) as rows, each
    checked against the rig; an insertion from zero, or, ``after`` the insertion's last
    row, a retraction from there."""
    withdraw = after is not None
    rows = []
    index = 0 if after is None else after.index + 1
    position_steps = 0 if after is None else round(rig.steps_per_mm * after.insertion_m * 1e3)
    previous_m = 0.0 if after is None else after.insertion_m
    eps_m = 1e-9  # the floating-point sums that built the schedule
    for r, (insertion, field_T) in enumerate(items):
        key = f"{name}[{r}]"
        increment_mm = (insertion - previous_m) * 1e3
        if withdraw and increment_mm > eps_m * 1e3:
            raise InputError(file, f"{key}.insertion_m",
                             f"goes out ({previous_m * 1e3:.6g} -> {insertion * 1e3:.6g} mm); "
                             "a retraction only withdraws")
        if not withdraw and increment_mm < -eps_m * 1e3:
            raise InputError(file, f"{key}.insertion_m",
                             f"goes backwards ({previous_m * 1e3:.6g} -> {insertion * 1e3:.6g} mm); "
                             "the runner only inserts")
        if abs(increment_mm) > increment_m * 1e3 + eps_m * 1e3:
            raise InputError(file, f"{key}.insertion_m",
                             f"increment {increment_mm:.6g} mm is beyond the problem's increment "
                             f"{increment_m * 1e3:.6g} mm (insertion.increment_m)")
        if rig.max_increment_mm is not None and abs(increment_mm) > rig.max_increment_mm + 1e-9:
            raise InputError(file, f"{key}.insertion_m",
                             f"increment {increment_mm:.4g} mm is beyond max_increment_mm "
                             f"{rig.max_increment_mm:g} of {rig.file}")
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
        rows.append(Row(index + r, insertion, tuple(field_T.tolist()), tuple(float(c) for c in currents),
                        int(target - position_steps), key))
        position_steps, previous_m = target, insertion
    return rows


def check_field(field_mT, rig: RigConfig) -> tuple[int, str] | None:
    """(axis index, why) if a field component [mT] is beyond ``max_field_mT``, else None."""
    for k, axis in enumerate(AXES):
        value = float(field_mT[k])
        if not np.isfinite(value) or abs(value) > rig.max_field_mT[k] + _FIELD_SLACK_mT:
            return k, (f"B_{axis} = {value:.4g} mT is beyond max_field_mT "
                       f"{rig.max_field_mT[k]:g} of {rig.file}")
    return None
