"""What a run measured, read back from its run log (docs/as_built.md, "Observing a run").

A run log (``mcr-opt run --log``, JSON Lines) holds per row the field sent and the
insertion, and, when the rig has a tracker, the frame read *before* the row's field: the
robot after the rows before it. ``run --observe`` adds a ``final_reading`` after the last
row. :func:`read_runs` turns the complete runs of a log into :class:`Run` records, every
value checked; a frame the runner found implausible or the closed loop refused, or whose
point count does not match the insertion it was read at, is dropped and counted, never
fitted.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import check_input_size
from ..replay.chain import MAX_FIELD_T

SPACING_MM = 1.0  # points-v1: one point every 1 mm of arc


@dataclass(frozen=True)
class Observation:
    """One measured frame: the robot after the first ``rows_before`` commands of its run."""

    rows_before: int
    insertion_m: float
    points_mm: np.ndarray  # (n, 3): arc 1, 2, ... n mm, nominal base frame
    where: str  # "line L" of the log, for messages


@dataclass(frozen=True)
class Run:
    """One complete run of a log: the commands as sent, in order, and what was measured."""

    file: str
    commands: tuple  # ((insertion_m, field_T (3,)), ...) per row, world frame
    observations: tuple  # of Observation
    dropped: tuple  # ("line L", why) of frames not fitted
    robot: dict  # the start line's robot fingerprint
    outcome: str = "completed"  # the end line's: a run cut short by a fault still holds its frames

    @property
    def n_points(self) -> int:
        return int(sum(len(o.points_mm) for o in self.observations))


def read_runs(path, fingerprint: dict) -> list[Run]:
    """The complete runs in the log ``path`` whose robot is ``fingerprint`` (the
    solution's, :func:`mcr_opt.solution.robot_fingerprint`). InputError naming the
    file and the line for a line that is not JSON, a run without its end line (a
    truncated log), a run of another robot, a row without its field, insertion or
    measured points, a point that is not finite, or a log with no complete run."""
    path = Path(path)
    check_input_size(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise InputError(path, None, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, None, f"cannot read: {exc}") from None
    runs, current = [], None
    for number, text in enumerate(lines, start=1):
        if not text.strip():
            continue
        where = f"line {number}"
        try:
            entry = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(path, where, f"is not JSON ({exc.msg}): a truncated or damaged run log") from None
        if not isinstance(entry, dict) or not isinstance(entry.get("event"), str):
            raise InputError(path, where, "is not a run-log event (an object with \"event\")")
        event = entry["event"]
        if event == "start":
            if current is not None:
                raise InputError(path, current["where"], "this run has no end line: a truncated run log")
            current = _start(path, where, entry, fingerprint)
        elif current is None:
            raise InputError(path, where, f"a {event!r} line before any start line: not a run log")
        elif event == "row":
            _row(path, where, entry, current)
        elif event == "final_reading":
            if "insertion_m" not in entry:
                raise InputError(path, f"{where}: insertion_m", "is required in a final_reading line")
            insertion = _insertion(path, where, entry["insertion_m"], current)
            if current["commands"]:  # (the robot after no row is not out: nothing to see)
                _frame(path, where, entry, current, len(current["commands"]), insertion)
        elif event == "end":
            runs.append(Run(str(path), tuple(current["commands"]), tuple(current["observations"]),
                            tuple(current["dropped"]), current["robot"], str(entry.get("outcome", ""))))
            current = None
    if current is not None:
        raise InputError(path, current["where"], "this run has no end line: a truncated run log")
    if not runs:
        raise InputError(path, None, "holds no complete run")
    return runs


def _start(path, where, entry, fingerprint) -> dict:
    robot = entry.get("robot")
    if not isinstance(robot, dict) or "sha256" not in robot:
        raise InputError(path, f"{where}: robot", "is missing: the log does not say which robot ran "
                         "(record runs with this version of mcr-opt run)")
    if robot.get("n_links") != fingerprint.get("n_links"):
        raise InputError(path, f"{where}: robot.n_links", f"is {robot.get('n_links')!r}; the solution's robot has "
                         f"{fingerprint.get('n_links')} links: a log of another robot")
    length, want = robot.get("link_length_m"), fingerprint.get("link_length_m")
    if not (isinstance(length, (int, float)) and not isinstance(length, bool) and want
            and abs(length - want) <= 1e-9 * max(1.0, abs(want))):
        raise InputError(path, f"{where}: robot.link_length_m", f"is {length!r}; the solution's links are {want} m: "
                         "a log of another robot")
    if robot.get("sha256") != fingerprint.get("sha256"):
        raise InputError(path, f"{where}: robot.sha256", "is not the solution's robot (its moments or stiffness "
                         "differ): a log of another robot")
    return {"where": where, "robot": robot, "commands": [], "observations": [], "dropped": []}


def _row(path, where, entry, run) -> None:
    for key in ("insertion_m", "field_T"):
        if key not in entry:
            raise InputError(path, f"{where}: {key}", "is required in a row line")
    insertion = _insertion(path, where, entry["insertion_m"], run)
    try:
        field = np.asarray(entry["field_T"], dtype=float)
    except (TypeError, ValueError):
        field = None
    if field is None or field.shape != (3,) or not np.all(np.isfinite(field)):
        raise InputError(path, f"{where}: field_T", "must be three finite numbers")
    if np.max(np.abs(field)) > MAX_FIELD_T:
        raise InputError(path, f"{where}: field_T", f"is {field.tolist()} T: beyond {MAX_FIELD_T:g} T per axis")
    if "measured_points_mm" not in entry:
        raise InputError(path, f"{where}: measured_points_mm", "is missing: the run had no tracker "
                         "(record it with mcr-opt run --observe)")
    rows_before = len(run["commands"])
    previous = run["commands"][-1][0] if run["commands"] else 0.0
    loop = entry.get("closed_loop")
    status = str(loop.get("status", "")) if isinstance(loop, dict) else ""
    if "refused frame" in status:  # the closed loop's judge refused it (mirrored, frozen, ...)
        run["dropped"].append((where, str(status)))
    else:
        _frame(path, where, entry, run, rows_before, previous)
    run["commands"].append((insertion, field))


def _insertion(path, where, value, run) -> float:
    """A logged insertion: a number within the robot's length (a bool is no number)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise InputError(path, f"{where}: insertion_m", f"must be a finite number >= 0, got {value!r}")
    length = run["robot"].get("n_links", 0) * run["robot"].get("link_length_m", 0.0)
    if value > length + 1e-9:
        raise InputError(path, f"{where}: insertion_m", f"is {value * 1e3:.6g} mm, beyond the robot's "
                         f"{length * 1e3:.6g} mm")
    return float(value)


def _frame(path, where, entry, run, rows_before: int, insertion_m) -> None:
    """The frame of a row (read before it) or of the final reading, checked and kept or dropped."""
    raw = entry.get("measured_points_mm")
    if raw is None:
        run["dropped"].append((where, entry.get("tracker") or "no frame"))
        return
    try:
        points = np.asarray(raw, dtype=float).reshape(-1, 3)
    except (TypeError, ValueError):
        raise InputError(path, f"{where}: measured_points_mm", "must be a list of [x, y, z] points") from None
    if not np.all(np.isfinite(points)):
        raise InputError(path, f"{where}: measured_points_mm", "holds a point that is not finite")
    if entry.get("tracker"):  # the runner found it implausible: its reason is logged beside it
        run["dropped"].append((where, f"implausible: {entry['tracker']}"))
        return
    insertion = float(insertion_m or 0.0)
    want = int(math.floor(insertion * 1e3 / SPACING_MM + 1e-6))
    if not want - 1 <= len(points) <= want or (want and not len(points)):
        run["dropped"].append((where, f"{len(points)} points at {insertion * 1e3:.3f} mm inserted"))
        return
    if len(points):
        run["observations"].append(Observation(rows_before, insertion, points, where))
