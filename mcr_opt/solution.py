"""``solution.json`` (docs/file-formats.md): built from a design, and read back with every value checked."""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field

import numpy as np

from .environment import NONE as NO_ENVIRONMENT
from .environment import Environment, environment_from_json
from .errors import InputError
from .fileio import atomic_write_json, check_array, check_number, read_json
from .record import IN_CODE, FrozenFields, thawed

FORMAT = "mcr-opt/solution"
VERSION = 1


def build_solution(problem, best, results, solve_time_s: float, steps: list, path_points_world,
                   extra: dict | None = None, replay=None) -> dict:
    """The solution document for the chosen start ``best`` (a multistart.StartResult);
    ``path_points_world`` (N+1, 3) are the desired path's link points, world frame;
    ``replay``: the replay whose metrics it reports (default the start's own; with a
    lumen, the replay in it, as `simulate` replays the file)."""
    robot = problem.robot
    replay = replay or best.replay
    lumen = getattr(problem, "lumen", None)
    sol = {
        "format": FORMAT, "version": VERSION,
        "problem": problem.name,
        "description": problem.description,
        "formulation": problem.formulation,
        "base_frame": {"origin_m": problem.base_origin_m, "rotation": problem.base_rotation},
        "robot": {**robot.to_json(), "magnetization_Am2": robot.link_moment_Am2 * np.asarray(best.directions)},
        "path": {"link_points_m": path_points_world},
        "lumen": None if lumen is None else lumen.to_json(),
        "steps": steps,
        "schedule": [{"insertion_m": s, "field_T": B} for s, B in best.schedule],
        "insertion": {"increment_m": problem.increment_m, "rate_hz": problem.rate_hz},
        "environment": problem.environment.to_json(),
        "metrics": {
            "mean_spatial_error_mm": replay.mean_spatial_error_mm,
            "step_mean_error_mm": replay.step_mean_error_mm,
            "max_twist_deg": replay.max_twist_deg,
            "stable_throughout": replay.stable_throughout,
            "min_hessian_eig": float(min((f.min_hessian_eig for f in replay.frames), default=0.0)),
            "replay_segments_per_link": replay.segments_per_link,
            **replay.contact_metrics(),
            "solve_time_s": solve_time_s,
            "starts": len(results),
            "starts_converged": int(sum(r.converged for r in results)),
            "starts_dropped": int(sum(r.dropped for r in results)),
            "starts_capped": int(sum(r.capped for r in results)),
            "chosen_start": best.index,
            "seed": problem.seed,
        },
        "starts": [{"index": r.index, "converged": r.converged, "status": r.design.status,
                    "objective": r.design.objective, "iterations": r.design.iterations,
                    "mean_spatial_error_mm": r.replay.mean_spatial_error_mm,
                    "stable_throughout": r.replay.stable_throughout,
                    "robust_objective_mm": r.objective_value, "seconds": r.seconds}
                   for r in results],
    }
    if extra:
        sol.update(extra)
    return sol


@dataclass(frozen=True)
class Solution(FrozenFields):
    """A solution file read once, every value checked: what a replay, the rig and every
    report need (docs/file-formats.md). The record is read-only (arrays, rows and
    mappings included); :meth:`replace` makes a checked copy and :meth:`save` writes what
    the record holds: :attr:`document` is the source document (the keys the record does
    not model, such as ``steps`` and ``starts``) with every key the record holds written
    from the record, so the two never disagree."""

    name: str
    n_links: int
    link_length_m: float
    joint_stiffness: np.ndarray  # (N, 3)
    moments_body_Am2: np.ndarray  # (N, 3)
    base_origin_m: np.ndarray
    base_rotation: np.ndarray
    path_points_m: np.ndarray | None
    schedule: tuple  # ((insertion_m, field_T (3,)), ...)
    retraction_schedule: tuple | None = None  # the designed way out (``retraction``), if any
    environment: Environment = NO_ENVIRONMENT  # gravity and buoyancy (mcr_opt.environment)
    diameter_m: float | None = None  # the robot's outer diameter, when the file has it (a lumen or gravity needs it)
    lumen: object = None  # mcr_opt.lumen.Lumen, or None
    metrics: dict = field(default_factory=dict)  # the solve's replay metrics, as written
    design: dict | None = None  # how the schedule was made (solver, field_parametrization, robust)
    source_document: dict = field(default_factory=dict, repr=False, compare=False)
    file: str = ""  # where it was read from ("" when made in memory)

    @property
    def weight_N_per_m(self) -> np.ndarray:
        """The robot's weight minus buoyancy per unit length, world frame [N/m]."""
        return self.environment.weight_N_per_m(self.diameter_m)

    @property
    def robust(self) -> dict | None:
        """``design.robust``: the scenarios designed against, or None."""
        return (self.design or {}).get("robust")

    @property
    def document(self) -> dict:
        """The solution document of this record (a fresh, writable dict: changing it
        changes nothing here)."""
        doc = thawed(self.source_document)
        doc.setdefault("format", FORMAT)
        doc.setdefault("version", VERSION)
        doc["problem"] = self.name
        robot = doc.setdefault("robot", {})
        robot.update({"n_links": thawed(self.n_links), "link_length_m": thawed(self.link_length_m),
                      "joint_stiffness_Nm_per_rad": thawed(self.joint_stiffness),
                      "magnetization_Am2": thawed(self.moments_body_Am2)})
        if self.diameter_m is None:
            robot.pop("diameter_m", None)
        else:
            robot["diameter_m"] = thawed(self.diameter_m)
        frame = doc["base_frame"] if isinstance(doc.get("base_frame"), dict) else {}
        doc["base_frame"] = {**frame, "origin_m": thawed(self.base_origin_m), "rotation": thawed(self.base_rotation)}
        if self.path_points_m is None:
            if isinstance(doc.get("path"), dict):
                doc["path"].pop("link_points_m", None)
        else:
            path = doc["path"] if isinstance(doc.get("path"), dict) else {}
            doc["path"] = {**path, "link_points_m": thawed(self.path_points_m)}
        doc["schedule"] = _row_documents(self.schedule)
        if self.retraction_schedule is None:
            doc.pop("retraction", None)
        else:
            doc["retraction"] = {**(doc.get("retraction") or {"version": RETRACTION_VERSION}),
                                 "schedule": _row_documents(self.retraction_schedule)}
        if self.environment != NO_ENVIRONMENT or doc.get("environment") is not None:
            doc["environment"] = self.environment.to_json()  # (absent or null stays so: no gravity)
        if self.lumen is not None or "lumen" in doc:
            doc["lumen"] = None if self.lumen is None else self.lumen.to_json()
        doc["metrics"] = thawed(self.metrics)
        if self.design is not None or "design" in doc:
            doc["design"] = thawed(self.design)
        return doc

    def with_environment(self, environment: Environment) -> "Solution":
        """The same solution replayed in another environment (``simulate --environment``;
        an :class:`Environment` is checked where it is made, and the replay checks what
        it needs of the robot, naming the file)."""
        return dataclasses.replace(self, environment=environment)

    def replace(self, **changes) -> "Solution":
        """A copy with ``changes`` (field names), checked as the file reader checks a
        solution file (InputError naming the key, the file ``<in code>``)."""
        known = {f.name for f in dataclasses.fields(self)} - {"source_document", "file"}
        for name in changes:
            if name not in known:
                raise InputError(IN_CODE, name, f"unknown key; Solution has {', '.join(sorted(known))}")
        candidate = dataclasses.replace(self, **changes)
        if set(changes) & PHYSICS and "metrics" not in changes:
            # another robot, path or schedule: what the source said of its replay is not
            # this record's (its metrics, design steps and starts are dropped, not kept stale)
            source = {k: v for k, v in thawed(self.source_document).items() if k not in DERIVED}
            candidate = dataclasses.replace(candidate, metrics={}, source_document=source)
        try:
            doc = candidate.document
        except (TypeError, ValueError, AttributeError) as err:
            raise InputError(IN_CODE, ", ".join(sorted(changes)), f"cannot be written as a solution: {err}") from None
        checked = solution_from_document(doc, IN_CODE)
        return dataclasses.replace(checked, file=self.file)

    @property
    def fingerprint(self) -> dict:
        """The robot's :func:`robot_fingerprint` (what a run log records of it)."""
        return robot_fingerprint(self.document)

    def save(self, path) -> None:
        """Write :attr:`document` as a solution file (atomically: the old file until the new is whole)."""
        atomic_write_json(path, self.document)


def robot_fingerprint(document: dict) -> dict:
    """What names the robot of a run log: its link count, link length and the sha256 of
    its designed moments and joint stiffness as float64 numbers (``mcr-opt identify``
    refuses a log whose robot is not the solution's)."""
    robot = document.get("robot", {})
    numbers = np.concatenate([np.asarray(robot.get("magnetization_Am2", []), dtype=float).ravel(),
                              np.asarray(robot.get("joint_stiffness_Nm_per_rad", []), dtype=float).ravel()])
    return {"n_links": robot.get("n_links"), "link_length_m": robot.get("link_length_m"),
            "sha256": hashlib.sha256(numbers.astype("<f8").tobytes()).hexdigest()}


# the fields that change what a replay of the record gives, and the keys of a solution
# document that were computed from them
PHYSICS = {"n_links", "link_length_m", "joint_stiffness", "moments_body_Am2", "base_origin_m", "base_rotation",
           "path_points_m", "schedule", "retraction_schedule", "environment", "diameter_m", "lumen"}
DERIVED = ("steps", "starts")


def _row_documents(rows) -> list:
    return [{"insertion_m": float(s), "field_T": np.asarray(B, dtype=float).tolist()} for s, B in rows]


LoadedSolution = Solution  # the name the replay and the rig knew it by


@dataclass(frozen=True)
class Schedule:
    """A solution's schedule as the rig and the replay read it, checked."""

    n_links: int
    link_length_m: float
    increment_m: float  # the problem's rig increment (1 mm for a file without the key)
    rows: list  # [(insertion_m, field_T (3,))]
    retraction: list | None = None  # the same, of ``retraction.schedule`` when there is one

    @property
    def robot_length_m(self) -> float:
        return self.n_links * self.link_length_m


# Slack of a nanometre for the floating-point sums that built a schedule.
_EPS_M = 1e-9


def read_schedule_doc(doc: dict, path) -> Schedule:
    """The ``robot`` extent, ``insertion.increment_m`` and ``schedule`` of a solution
    document, every value checked (InputError naming the key). The one reader of the
    schedule: :func:`load_solution` and the rig's checks (rig/config.py) both use it."""
    robot = doc.get("robot")
    if not isinstance(robot, dict):
        raise InputError(path, "robot", "is required (n_links and link_length_m bound the insertion)")
    n = check_number(robot.get("n_links"), path, "robot.n_links", integer=True, min=1)
    l = check_number(robot.get("link_length_m"), path, "robot.link_length_m", min=0, min_exclusive=True)
    increment = 1e-3
    ins = doc.get("insertion")
    if ins is not None:
        if not isinstance(ins, dict):
            raise InputError(path, "insertion", "must be an object with increment_m")
        if "increment_m" in ins:
            increment = check_number(ins["increment_m"], path, "insertion.increment_m", min=0,
                                     min_exclusive=True)
    rows = _rows(doc.get("schedule"), path, "schedule", n * l)
    retraction = None
    if doc.get("retraction") is not None:
        retraction = _rows(retraction_items(doc["retraction"], path), path, "retraction.schedule", n * l)
        last = rows[-1][0]
        for i, (s, _) in enumerate(retraction):
            if s > last + _EPS_M:
                raise InputError(path, f"retraction.schedule[{i}].insertion_m",
                                 f"is {s * 1e3:.6g} mm, further out than the {last * 1e3:.6g} mm before it "
                                 "(a retraction only withdraws)")
            last = s
    return Schedule(n, l, increment, rows, retraction)


RETRACTION_VERSION = 1


def retraction_items(value, path) -> list:
    """The raw rows of a solution's ``retraction`` value (a table of ``version`` 1 with a
    non-empty ``schedule``), or InputError naming the key."""
    if not isinstance(value, dict):
        raise InputError(path, "retraction", "must be a table with version and schedule")
    if value.get("version") != RETRACTION_VERSION:
        raise InputError(path, "retraction.version", f"must be {RETRACTION_VERSION}, got {value.get('version')!r}")
    items = value.get("schedule")
    if not isinstance(items, list) or not items:
        raise InputError(path, "retraction.schedule", "must be a non-empty list of rows")
    return items


def _rows(items, path, name: str, length_m: float) -> list:
    """``[(insertion_m, field_T)]`` of the solution's row list ``name``, each row checked:
    an object with both keys, the insertion within the robot's length, a 3-vector field."""
    if not isinstance(items, list) or not items:
        raise InputError(path, name, "must be a non-empty list of rows")
    rows = []
    for r, item in enumerate(items):
        key = f"{name}[{r}]"
        if not isinstance(item, dict):
            raise InputError(path, key, "must be an object with insertion_m and field_T")
        for column in ("insertion_m", "field_T"):
            if column not in item:
                raise InputError(path, f"{key}.{column}", "is required")
        insertion = check_number(item["insertion_m"], path, f"{key}.insertion_m", min=0)
        if insertion > length_m + _EPS_M:
            raise InputError(path, f"{key}.insertion_m",
                             f"{insertion * 1e3:.6g} mm is beyond the robot's length {length_m * 1e3:.6g} mm "
                             "(robot.n_links x robot.link_length_m)")
        rows.append((insertion, check_array(item["field_T"], path, f"{key}.field_T", (3,))))
    return rows


def load_solution(path) -> Solution:
    """Read a solution file; any missing or bad value raises InputError naming the key."""
    return solution_from_document(read_json(path, FORMAT, VERSION), path)


def solution_from_document(doc: dict, path) -> Solution:
    """The :class:`Solution` of a solution document (read from ``path``, or made by
    ``solve``), every value checked: the one reader of a solution."""
    sched = read_schedule_doc(doc, path)
    n, l, robot = sched.n_links, sched.link_length_m, doc["robot"]
    k = check_array(robot.get("joint_stiffness_Nm_per_rad"), path, "robot.joint_stiffness_Nm_per_rad", (n, 3))
    if np.any(k <= 0):
        raise InputError(path, "robot.joint_stiffness_Nm_per_rad", "must be positive")
    m = check_array(robot.get("magnetization_Am2"), path, "robot.magnetization_Am2", (n, 3))
    base = doc.get("base_frame", {})
    if not isinstance(base, dict):
        raise InputError(path, "base_frame", "must be a table")
    origin = check_array(base.get("origin_m", [0, 0, 0]), path, "base_frame.origin_m", (3,))
    rot = check_array(base.get("rotation", np.eye(3).tolist()), path, "base_frame.rotation", (3, 3))
    if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
        raise InputError(path, "base_frame.rotation", "must be a proper rotation matrix")
    pts = None
    if isinstance(doc.get("path"), dict) and "link_points_m" in doc["path"]:
        pts = check_array(doc["path"]["link_points_m"], path, "path.link_points_m", (n + 1, 3))
    from .lumen import Lumen

    environment = environment_from_json(doc, path)
    diameter = None
    if "diameter_m" in robot or environment.active or doc.get("lumen") is not None:
        diameter = float(check_number(robot.get("diameter_m"), path, "robot.diameter_m", min=0, min_exclusive=True))
    lumen = Lumen.from_json(doc.get("lumen"), n + 1, path)
    if lumen is not None:
        if pts is None:
            raise InputError(path, "lumen", "needs path.link_points_m (the lumen is around the path)")
        lumen.check(path, "lumen.", robot_radius_m=diameter / 2)
    metrics = doc.get("metrics", {})
    if not isinstance(metrics, dict):
        raise InputError(path, "metrics", "must be an object")
    design = doc.get("design")
    if design is not None and not isinstance(design, dict):
        raise InputError(path, "design", "must be an object or null")
    return Solution(str(doc.get("problem", "")), n, l, k, m, origin, rot, pts, sched.rows, sched.retraction,
                    environment, diameter, lumen, dict(metrics), design, doc, str(path))


def retraction_document(schedule, **more) -> dict:
    """The solution's ``retraction`` value for field-first withdraw rows ``schedule``;
    ``more``: the keys that say how it was made and how it replays."""
    return {"version": RETRACTION_VERSION, "order": "field first, then withdraw",
            "schedule": _row_documents(schedule), **more}
