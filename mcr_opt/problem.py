"""Problem files (docs/file-formats.md): read once, check every value at the door, freeze.

This module parses and validates *text* only, and imports nothing above the core
(fileio, robot). Two keys name other files whose resolution needs higher layers:
``[robot] material = "file.toml"`` (calibration) and ``[path] centerline = "file.csv"``
(path planning). :func:`parse_problem` takes them as resolvers passed in; the usual
entry point, :func:`mcr_opt.problem_reader.load_problem`, passes the toolkit's own, so
the dependency arrows point down only.

Beyond the binding keys (docs/file-formats.md; all of them mean exactly what it says) a problem may hold:
``[base_frame] origin_mm, rotation``; ``[magnetization] directions`` (profile "fixed":
one body-frame direction per link, normalised on reading, zero rows for unmagnetised
links); ``[robot] material_group`` (default "reinforced" with a braid core, else
"unreinforced"); ``[field] parametrization = "steps" | "rows"`` (default "steps": one
field per design step, rows interpolated between them; "rows": every 1-increment row's
field is free; ``solve --field`` overrides it); ``[field] max_change_mT_per_row`` (the
largest change of any field component from one schedule row to the next, default 2 mT
or max_mT if smaller; used with "rows"); ``[path] design_steps = "all" | "final"``;
``[path] centerline`` beside ``joint_angles_deg`` (then the centerline is planned and must
agree within ``centerline_tolerance_deg``, default 1); ``[solver] options`` (passed to
IPOPT unchanged, over our defaults; strings and numbers only, checked against IPOPT by
:func:`mcr_opt.problem_reader.load_problem`), ``workers`` (processes; 0 = one per core) and
``max_evaluations`` (the budget of a start: IPOPT iterations of stage 2 for ``insertion``, default 30;
evaluations for ``least_squares``, 60; iterations for ``residual``, 500);
``[report] compare_moduli_kPa, compare_core_diameter_mm, ramp_rows, perturbation_deg``
(the free-space ramp comparison: one [Ex, Ey, Ez] or a list of them, with one core
diameter or a list); ``[robust]`` (field-error scenarios to design against; its keys are
read by :func:`mcr_opt.rig_conditions.robust_spec_from_section`); ``[environment]`` (gravity and
buoyancy, read by :func:`mcr_opt.environment.environment_from_section`; absent: left out);
``[lumen]`` (the duct around
the path, :class:`mcr_opt.lumen.Lumen`: ``radius_mm`` a number, one per path link point,
or, absent, the ``radius_mm`` column of the ``[path] centerline`` CSV; ``margin_mm``,
``wall``, ``wall_modulus_kPa``, ``wall_poisson_ratio``, ``designed``; docs/file-formats.md).

Every number has a range a real robot, coil and rig can have; outside it the file is
refused by key (exit 2). The ranges (lab units, as in the file):

=============================  ==========================================
robot.n_links                  1 .. 200 (integer)
robot.link_length_mm           0.1 .. 1000
robot.diameter_mm              0.05 .. 50
robot.core_diameter_mm         0 .. < diameter_mm
robot.magnetization_kA_per_m   > 0 .. 2000 (NdFeB itself is ~1000)
robot.moduli_kPa, report.*     0.1 .. 1e8 (0.1 kPa gel .. 100 GPa)
base_frame.origin_mm           within +-10000 (10 m) per axis
field.max_mT                   > 0 .. 1000
field.fixed_mT                 within +-max_mT per axis
field.max_change_mT_per_row    > 0 .. max_mT
path.joint_angles_deg          -180 .. 180
path.centerline_tolerance_deg  > 0 .. 180
insertion.increment_mm         0.01 .. link_length_mm, dividing it, <= 50 per link
insertion.rate_hz              0.01 .. 100
solver.starts                  1 .. 10000
solver.seed                    0 .. 2^32 - 1
solver.workers                 0 .. 256
solver.max_evaluations         1 .. 100000
report.ramp_rows               1 .. 10000
report.perturbation_deg        0 .. 10
lumen.radius_mm                > robot radius .. 500
lumen.margin_mm                0 .. 50
lumen.wall_modulus_kPa         0.01 .. 1e8
lumen.wall_poisson_ratio       0 .. 0.499
=============================  ==========================================
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from .environment import NONE as NO_ENVIRONMENT
from .environment import Environment, environment_from_section
from .errors import InputError
from .fileio import Section, check_number, read_toml
from .record import Record
from .robot import DIAMETER_MM, LINK_LENGTH_MM, MAGNETIZATION_KA_PER_M, MODULI_KPA, N_LINKS, Robot, check_moduli

if TYPE_CHECKING:  # the lumen module is imported only where a [lumen] table is read
    from .lumen import Lumen

__all__ = ["Problem", "parse_problem", "validate", "check_moduli", "N_LINKS", "LINK_LENGTH_MM", "DIAMETER_MM",
           "MAGNETIZATION_KA_PER_M", "MODULI_KPA"]

DEFAULT_MAX_CHANGE_MT_PER_ROW = 2.0

# bounds of the lab-unit keys (see the module docstring's table; [robot]'s in mcr_opt.robot)
COORDINATE_MM = 10000.0
MAX_FIELD_MT = 1000.0
INCREMENT_MM_MIN = 0.01
MAX_INCREMENTS_PER_LINK = 50
RATE_HZ = (0.01, 100.0)
STARTS = (1, 10000)
SEED_MAX = 2**32 - 1
WORKERS_MAX = 256
MAX_EVALUATIONS = (1, 100000)

# (material file, group, problem file, key of the reference) -> (Ex, Ey, Ez) in kPa
MaterialResolver = Callable[[Path, str, Path, str], tuple]
# (centerline CSV, robot) -> (joint angles (N, 3) rad, planning report dict)
CenterlinePlanner = Callable[[Path, Robot], tuple]
# (centerline CSV, link points (N+1, 3) base frame [m], problem file, key) -> radius (N+1,) [m]
RadiusReader = Callable[[Path, np.ndarray, Path, str], np.ndarray]


@dataclass(frozen=True)
class RampReport:
    """The free-space comparison of paper Sec. II-D: one magnetization, two materials."""

    compare_moduli_Pa: tuple  # one (Ex, Ey, Ez) per comparison material
    compare_core_diameter_m: tuple  # one per comparison material
    ramp_rows: int
    perturbation_rad: float


@dataclass(frozen=True)
class Problem(Record):
    """A checked problem (docs/file-formats.md): ``problem.replace(robot=problem.robot.replace(
    moduli_kPa=(500, 500, 5000)))`` makes another, checked by :func:`validate` as a file is."""

    name: str
    description: str
    file: str
    robot: Robot
    base_origin_m: np.ndarray
    base_rotation: np.ndarray  # world <- base
    profile: str
    fixed_directions: np.ndarray | None  # (N, 3) body frame, as given ([magnetization] directions)
    max_field_T: float  # per axis
    fixed_field_T: np.ndarray | None  # world frame
    path_joint_angles_rad: np.ndarray  # (N, 3)
    design_steps: str  # "all" | "final"
    increment_m: float
    rate_hz: float
    formulation: str | None  # None: the design's default (mcr_opt.design.formulations)
    starts: int | None  # None: the formulation's default
    seed: int
    workers: int
    max_evaluations: int | None = None  # per start: IPOPT iterations (insertion) or replays (least_squares)
    ipopt_options: dict = field(default_factory=dict)
    report: RampReport | None = None
    planning_report: dict | None = None  # set when the path came from a centerline
    field_parametrization: str | None = None  # None: the design's default (docs/file-formats.md, design)
    max_field_change_T: float = DEFAULT_MAX_CHANGE_MT_PER_ROW * 1e-3  # per component, per row
    robust: Any = None  # rig_conditions.RobustSpec (the default table without [robust]), None: nominal
    environment: Environment = NO_ENVIRONMENT  # gravity and buoyancy; default: left out

    @property
    def weight_N_per_m(self) -> np.ndarray:
        """The robot's weight minus buoyancy per unit length, world frame [N/m]."""
        return self.environment.weight_N_per_m(self.robot.diameter_m)
    lumen: Lumen | None = None  # None without a [lumen] table

    @property
    def segments_per_link(self) -> int:
        """Increments per link: the replay resolution at which the rig runs."""
        return int(round(self.robot.link_length_m / self.increment_m))

    @property
    def design_step_list(self) -> list[int]:
        n = self.robot.n_links
        return [n] if self.design_steps == "final" else list(range(1, n + 1))

    def field_to_base(self, B_world) -> np.ndarray:
        return np.asarray(B_world, dtype=float) @ self.base_rotation  # R0^T B, row form

    def check(self, file, prefix: str = "") -> None:
        self.robot.check(file, "robot.")
        validate(self, file)


def parse_problem(path, overrides: dict | None = None, *,
                  resolve_material: MaterialResolver | None = None,
                  plan_centerline: CenterlinePlanner | None = None,
                  read_radius: RadiusReader | None = None) -> Problem:
    """Read and validate a problem file; ``overrides`` replace ``[solver]``/``[field]`` values.

    ``overrides`` keys (None values are ignored): ``formulation``, ``starts``, ``seed``,
    ``workers``, ``max_evaluations`` (over ``[solver]``) and ``field_parametrization``
    (over ``[field] parametrization``); each is checked like the file's key and named by
    its command-line flag. ``resolve_material`` and ``plan_centerline`` turn the file
    references into numbers (see the module docstring); without them such a problem is
    refused by key.
    """
    path = Path(path)
    overrides = {k: v for k, v in (overrides or {}).items() if v is not None}
    top = Section(path, read_toml(path))
    name = top.string("name", required=True)
    description = top.string("description", "")
    robot = _robot(top, path, resolve_material)
    parts: dict[str, Any] = {}
    parts.update(_base_frame(top))
    parts.update(_magnetization(top, robot))
    parts.update(_field(top, overrides))
    parts.update(_path(top, path, robot, plan_centerline))
    parts.update(_insertion(top, robot))
    parts.update(_solver(top, overrides))
    parts.update(_report(top, path, robot, parts["fixed_field_T"]))
    parts.update(_robust(top))
    parts["environment"] = environment_from_section(top.sub("environment"))
    parts.update(_lumen(top, path, robot, parts["path_joint_angles_rad"], read_radius))
    top.finish()
    problem = Problem(name=name, description=description, file=str(path), robot=robot, **parts)
    validate(problem, path)
    return problem


def read_robot(path, resolve_material: MaterialResolver | None = None) -> Robot:
    """Only the ``[robot]`` table of a problem file, checked as :func:`parse_problem`
    checks it (for a command that needs the robot and not the problem: ``plan``)."""
    path = Path(path)
    return _robot(Section(path, read_toml(path)), path, resolve_material)


def validate(problem: Problem, file=None) -> None:
    """The checks that tie one section to another (acados' ``make_consistent``): run on
    every problem, read from a file or made by :meth:`Problem.replace`, naming the key."""
    file = problem.file if file is None else file
    robot = problem.robot
    n = robot.n_links
    for key, value in (("path.joint_angles_deg", problem.path_joint_angles_rad),
                       ("magnetization.directions", problem.fixed_directions)):
        if value is not None and np.shape(value) != (n, 3):
            raise InputError(file, key, f"must have shape ({n}, 3) for robot.n_links = {n}, "
                             f"got {np.shape(value)}")
    max_mT = problem.max_field_T * 1e3
    if problem.fixed_field_T is not None and np.any(np.abs(problem.fixed_field_T) * 1e3 > max_mT + 1e-9):
        raise InputError(file, "field.fixed_mT", f"exceeds the per-axis limit max_mT = {max_mT:g}")
    if not 0 < problem.max_field_change_T * 1e3 <= max_mT + 1e-9:
        raise InputError(file, "field.max_change_mT_per_row", f"must be in (0, max_mT = {max_mT:g}]")
    link_mm, inc_mm = robot.link_length_m * 1e3, problem.increment_m * 1e3
    if not INCREMENT_MM_MIN <= inc_mm <= link_mm * (1 + 1e-12):
        raise InputError(file, "insertion.increment_mm", f"must be {INCREMENT_MM_MIN} .. link_length_mm "
                         f"({link_mm:g}), got {inc_mm:g}")
    ratio = link_mm / inc_mm
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise InputError(file, "insertion.increment_mm", f"must divide link_length_mm ({link_mm:g}) "
                         "into whole segments")
    if round(ratio) > MAX_INCREMENTS_PER_LINK:
        raise InputError(file, "insertion.increment_mm", f"more than {MAX_INCREMENTS_PER_LINK} increments "
                         "per link is not supported")
    if problem.report is not None and any(c >= robot.diameter_m for c in problem.report.compare_core_diameter_m):
        raise InputError(file, "report.compare_core_diameter_mm", "must be smaller than diameter_mm")
    if problem.lumen is not None:
        problem.lumen.check(file, "lumen.", n_points=n + 1, robot_radius_m=robot.diameter_m / 2)
    for key, (lo, hi) in _SOLVER_BOUNDS.items():
        value = getattr(problem, key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, np.integer))
                                  or not lo <= value <= hi):
            raise InputError(file, f"solver.{key}", f"must be an integer {lo} .. {hi}, got {value!r}")


# ----------------------------------------------------------------------------- tables
def _robot(top: Section, path: Path, resolve_material: MaterialResolver | None) -> Robot:
    """[robot] (:meth:`mcr_opt.robot.Robot.from_section`)."""
    return Robot.from_section(top.sub("robot", required=True), resolve_material)


def _base_frame(top: Section) -> dict:
    """[base_frame]: where the insertion point sits in the coil frame, and how it is turned."""
    sec = top.sub("base_frame")
    origin = sec.array("origin_mm", (3,), [0.0, 0.0, 0.0], min=-COORDINATE_MM, max=COORDINATE_MM) * 1e-3
    rotation = np.eye(3)
    if sec.has("rotation"):
        rotation = sec.array("rotation", (3, 3))
        if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6) or np.linalg.det(rotation) < 0:
            raise sec.error("rotation", "must be a proper rotation matrix (orthonormal, det +1)")
    sec.finish()
    return {"base_origin_m": origin, "base_rotation": rotation}


def _magnetization(top: Section, robot: Robot) -> dict:
    """[magnetization]: the profile's name and its keys, read as given; the profile
    (design/magnetization.py) checks them when the design is settled."""
    sec = top.sub("magnetization")
    profile = sec.string("profile", "free")
    directions = (sec.array("directions", (robot.n_links, 3), min=-1e6, max=1e6)
                  if sec.has("directions") else None)
    sec.finish()
    return {"profile": profile, "fixed_directions": directions}


def _field(top: Section, overrides: dict) -> dict:
    """[field]: the coil's per-axis limit, an optional fixed field, how the schedule is free."""
    sec = top.sub("field")
    max_mT = sec.number("max_mT", 30.0, min=0, min_exclusive=True, max=MAX_FIELD_MT)
    fixed = None
    if sec.has("fixed_mT"):
        fixed_mT = sec.array("fixed_mT", (3,))
        if np.any(np.abs(fixed_mT) > max_mT):
            raise sec.error("fixed_mT", f"exceeds the per-axis limit max_mT = {max_mT}")
        fixed = fixed_mT * 1e-3
    # the name is checked against the design's registry (mcr_opt.design.fields), which
    # this layer does not import; None means the design's default
    parametrization = sec.string("parametrization") if sec.has("parametrization") else None
    if overrides.get("field_parametrization"):
        parametrization = overrides["field_parametrization"]
    change = sec.number("max_change_mT_per_row", min(DEFAULT_MAX_CHANGE_MT_PER_ROW, max_mT),
                        min=0, min_exclusive=True, max=max_mT)
    sec.finish()
    return {"max_field_T": max_mT * 1e-3, "fixed_field_T": fixed, "field_parametrization": parametrization,
            "max_field_change_T": change * 1e-3}


def _path(top: Section, path: Path, robot: Robot, plan_centerline: CenterlinePlanner | None) -> dict:
    """[path]: the desired joint angles, given or planned from a centerline (or both, checked)."""
    sec = top.sub("path", required=True)
    design_steps = sec.string("design_steps", "all", choices=("all", "final"))
    planning_report = None
    has_angles, has_centerline = sec.has("joint_angles_deg"), sec.has("centerline")
    if not (has_angles or has_centerline):
        raise sec.error("joint_angles_deg", "give joint_angles_deg or centerline (or both)")
    tolerance = sec.number("centerline_tolerance_deg", 1.0, min=0, min_exclusive=True, max=180)
    q = None
    if has_angles:
        q = np.radians(sec.array("joint_angles_deg", (robot.n_links, 3), min=-180, max=180))
    if has_centerline:
        centerline = sec.string("centerline")
        if plan_centerline is None:
            raise sec.error("centerline", "this reader cannot plan centerlines "
                            "(use mcr_opt.problem_reader.load_problem)")
        planned, planning_report = plan_centerline(path.parent / centerline, robot)
        if q is None:
            q = planned
        else:
            # both: the angles are the path, the centerline is where they came from;
            # a problem whose two descriptions disagree is refused
            worst = float(np.degrees(np.max(np.abs(planned - q))))
            planning_report = {**planning_report, "max_difference_deg": worst}
            if worst > tolerance:
                raise sec.error("centerline", f"plans to joint angles up to {worst:.2f} deg away from "
                                f"joint_angles_deg (centerline_tolerance_deg = {tolerance})")
    sec.finish()
    return {"path_joint_angles_rad": q, "design_steps": design_steps, "planning_report": planning_report}


def _insertion(top: Section, robot: Robot) -> dict:
    """[insertion]: the rig's increment and its rate (whole segments per link: :func:`validate`)."""
    sec = top.sub("insertion")
    inc_mm = sec.number("increment_mm", 1.0, min=INCREMENT_MM_MIN)
    rate = sec.number("rate_hz", 2.0, min=RATE_HZ[0], max=RATE_HZ[1])
    sec.finish()
    return {"increment_m": inc_mm * 1e-3, "rate_hz": rate}


_SOLVER_BOUNDS = {"starts": STARTS, "seed": (0, SEED_MAX), "workers": (0, WORKERS_MAX),
                  "max_evaluations": MAX_EVALUATIONS}


def _solver(top: Section, overrides: dict) -> dict:
    """[solver]: formulation, multistart size, seed, processes and IPOPT options."""
    sec = top.sub("solver")
    # the formulation's name is checked against the design's registry
    # (mcr_opt.design.formulations), which this layer does not import; None means the
    # design's default, and so do None starts (each formulation has its own default)
    file_formulation = sec.string("formulation") if sec.has("formulation") else None
    formulation = overrides.get("formulation") or file_formulation
    defaults = {"starts": None, "seed": 0, "workers": 0, "max_evaluations": None}
    values = {}
    for key, (lo, hi) in _SOLVER_BOUNDS.items():
        values[key] = int(sec.number(key, integer=True, min=lo, max=hi)) if sec.has(key) else defaults[key]
        if key in overrides:
            flag = "--" + key.replace("_", "-")
            values[key] = int(check_number(overrides[key], flag, None, integer=True, min=lo, max=hi))
    options = sec.raw("options", {})
    if not isinstance(options, dict):
        raise sec.error("options", "must be a table of IPOPT options")
    for opt, value in options.items():
        # IPOPT takes strings, integers and reals; TOML booleans, arrays and tables have no
        # IPOPT meaning (IPOPT's switches are the strings "yes" / "no")
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            raise sec.error(f"options.{opt}", f"must be a string or a number (IPOPT switches are "
                            f'"yes"/"no"), got {value!r}')
        if isinstance(value, float):
            check_number(value, sec.file, sec.key(f"options.{opt}"))
    sec.finish()
    return {"formulation": formulation, **values, "ipopt_options": dict(options)}


def _report(top: Section, path: Path, robot: Robot, fixed_field_T) -> dict:
    """[report]: the free-space ramp comparison against other materials (paper Sec. II-D)."""
    if not top.has("report"):
        return {"report": None}
    sec = top.sub("report")
    raw = sec.raw("compare_moduli_kPa", required=True)
    nested = isinstance(raw, list) and bool(raw) and isinstance(raw[0], list)
    compare = check_moduli(raw, sec.file, sec.key("compare_moduli_kPa"),
                           (None, 3) if nested else (3,)).reshape(-1, 3) * 1e3
    if len(compare) > 20:
        raise sec.error("compare_moduli_kPa", f"at most 20 comparison materials, got {len(compare)}")
    core_raw = sec.raw("compare_core_diameter_mm", 0.0)
    cores = sec.array("compare_core_diameter_mm", (len(compare),) if isinstance(core_raw, list) else (),
                      min=0) * 1e-3
    cores = np.broadcast_to(cores, (len(compare),))
    rows = int(sec.number("ramp_rows", 20, integer=True, min=1, max=10000))
    pert = np.radians(sec.number("perturbation_deg", 0.5, min=0, max=10))
    sec.finish()
    if fixed_field_T is None:
        raise InputError(path, "report", "the ramp comparison needs [field] fixed_mT")
    return {"report": RampReport(tuple(tuple(float(x) for x in row) for row in compare),
                                 tuple(float(c) for c in cores), rows, float(pert))}


def _robust(top: Section) -> dict:
    """[robust]: field-error scenarios to design against (read by :mod:`mcr_opt.rig_conditions`).
    Without the table, the default rig-error table (``rig_conditions.DEFAULT_ROBUST``): a new
    path is designed against the rig's errors unless ``solve --no-robust`` says otherwise, or
    the file says ``[robust] nominal = true`` (a problem that is nominal on purpose, alone in
    its table)."""
    # rig_conditions sits beside problem in the core (it knows coil errors, not planning or
    # calibration); imported here so that problems without the table never need it
    from .rig_conditions import default_robust_spec, robust_spec_from_section

    if not top.has("robust"):
        return {"robust": default_robust_spec()}
    sec = top.sub("robust")
    if sec.has("nominal"):
        if not sec.boolean("nominal"):
            raise sec.error("nominal", "must be true or left out (false is what a table of error sizes says)")
        sec.finish()  # nominal = true alone: any error size beside it is a contradiction
        return {"robust": None}
    return {"robust": robust_spec_from_section(sec, present=True)}  # an empty table is an error


def _lumen(top: Section, path: Path, robot: Robot, q_path, read_radius: RadiusReader | None) -> dict:
    """[lumen]: the duct's radius at the path's link points, the margin and the wall law
    (checked by :meth:`mcr_opt.lumen.Lumen.from_section`; against the robot by :func:`validate`)."""
    if not top.has("lumen"):
        return {"lumen": None}
    from . import model
    from .lumen import Lumen

    sec = top.sub("lumen")
    radius_mm = None
    if not sec.has("radius_mm"):
        if not top.sub("path").has("centerline"):
            raise sec.error("radius_mm", "is required (a number, one per path link point, or a radius_mm "
                            "column in the [path] centerline CSV)")
        if read_radius is None:
            raise sec.error("radius_mm", "this reader cannot read centerline files "
                            "(use mcr_opt.problem_reader.load_problem)")
        csv = path.parent / top.sub("path").string("centerline")
        points = model.chain_points(q_path, robot.link_length_m)
        radius_mm = np.asarray(read_radius(csv, points, path, sec.key("radius_mm")), dtype=float) * 1e3
    return {"lumen": Lumen.from_section(sec, robot.n_links + 1, radius_mm)}
