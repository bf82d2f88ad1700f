"""Reading and validating RAMPS.csv and SPECIMENS.toml (docs/calibration.md) at the door."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import Section, check_number, data_lines, read_text, read_toml

MODES = ("bending", "twisting")
COLUMNS = ("specimen", "mode", "repetition", "field_mT", "angle_deg")
MAX_FIELD_MT = 1000.0  # far beyond any coil; a larger value is a unit slip (T vs mT)
# Specimen ranges (the problem file's, mcr_opt.problem, for the same quantities; a
# specimen may be longer than a link, up to a metre):
LENGTH_MM = (0.1, 1000.0)
DIAMETER_MM = (0.05, 50.0)
MAGNETIZATION_KA_PER_M = 2000.0
MAX_SPECIMENS = 1000
MAX_READINGS = 100_000  # rows of RAMPS.csv: a ramp is tens of readings; the bootstrap refits all
MAX_REPETITION = 10_000


@dataclass(frozen=True)
class Specimen:
    """One specimen's geometry and magnetization, SI units."""

    name: str
    group: str
    length_m: float
    diameter_m: float
    core_diameter_m: float
    magnetization_A_per_m: float


@dataclass(frozen=True)
class Ramps:
    """All readings of RAMPS.csv as parallel arrays (one entry per row, file order)."""

    file: str
    specimen: np.ndarray  # str
    mode: np.ndarray  # str
    repetition: np.ndarray  # int
    field_T: np.ndarray
    angle_rad: np.ndarray
    rising: np.ndarray  # bool: field increasing (up-ramp) at this reading
    line: np.ndarray  # int, the line in the file (header is line 1)

    def __len__(self) -> int:
        return len(self.field_T)


def read_specimens(path) -> dict[str, Specimen]:
    """Read SPECIMENS.toml: one table per specimen, lab units, unknown keys refused."""
    path = Path(path)
    table = read_toml(path)
    if not table:
        raise InputError(path, None, "holds no specimen tables")
    if len(table) > MAX_SPECIMENS:
        raise InputError(path, None, f"{len(table)} specimens; at most {MAX_SPECIMENS}")
    specimens = {}
    for name, value in table.items():
        if not isinstance(value, dict):
            raise InputError(path, name, "must be a table of one specimen ([name] with length_mm, ...)")
        sec = Section(path, value, f"{name}.")
        length = sec.number("length_mm", required=True, min=LENGTH_MM[0], max=LENGTH_MM[1])
        diameter = sec.number("diameter_mm", required=True, min=DIAMETER_MM[0], max=DIAMETER_MM[1])
        core = sec.number("core_diameter_mm", required=True, min=0)
        if core >= diameter:
            raise sec.error("core_diameter_mm", f"must be smaller than diameter_mm ({diameter})")
        magnet = sec.number("magnetization_kA_per_m", required=True, min=0, min_exclusive=True,
                            max=MAGNETIZATION_KA_PER_M)
        group = sec.string("group", required=True)
        if not group.strip():
            raise sec.error("group", "must not be empty")
        sec.finish()
        specimens[name] = Specimen(name, group, length * 1e-3, diameter * 1e-3, core * 1e-3,
                                   magnet * 1e3)
    return specimens


def read_ramps(path, specimens: dict[str, Specimen], specimens_file="SPECIMENS.toml") -> Ramps:
    """Read RAMPS.csv; a bad row raises InputError keyed ``line N, column C``.

    Rows of one (specimen, repetition) must be in time order: the ramp direction of a
    reading (up = field increasing) is taken from the field of its neighbours. Blank
    lines and lines starting with ``#`` are skipped; extra columns are ignored.
    """
    path = Path(path)
    text = read_text(path)

    rows = data_lines(text)
    if not rows:
        raise InputError(path, None, "is empty (expected a header " + ",".join(COLUMNS) + ")")
    header_line, header_text = rows[0]
    header = [h.strip() for h in next(csv.reader([header_text]))]
    for col in COLUMNS:
        if col not in header:
            raise InputError(path, f"line {header_line}", f"missing column {col!r} (need {','.join(COLUMNS)})")
    index = {col: header.index(col) for col in COLUMNS}
    if len(rows) == 1:
        raise InputError(path, None, "has a header but no readings")
    if len(rows) - 1 > MAX_READINGS:
        raise InputError(path, None, f"{len(rows) - 1} readings; at most {MAX_READINGS}")

    out = {c: [] for c in COLUMNS}
    line_numbers = []
    mode_of = {}
    for lineno, raw in rows[1:]:
        fields = next(csv.reader([raw]))
        if len(fields) != len(header):
            raise InputError(path, f"line {lineno}", f"expected {len(header)} fields, got {len(fields)}")

        def cell(col):
            return fields[index[col]].strip()

        def where(col):
            return f"line {lineno}, column {col}"

        name = cell("specimen")
        if name not in specimens:
            raise InputError(path, where("specimen"),
                             f"specimen {name!r} is not in {specimens_file}")
        mode = cell("mode")
        if mode not in MODES:
            raise InputError(path, where("mode"), f"must be one of {', '.join(MODES)}; got {mode!r}")
        if mode_of.setdefault(name, mode) != mode:
            raise InputError(path, where("mode"), f"specimen {name!r} was {mode_of[name]} on an earlier line; "
                             "one specimen, one magnetization, one mode")
        rep = _number(cell("repetition"), path, where("repetition"), integer=True, min=0, max=MAX_REPETITION)
        field = _number(cell("field_mT"), path, where("field_mT"), min=-MAX_FIELD_MT)
        if field > MAX_FIELD_MT:
            raise InputError(path, where("field_mT"), f"must be <= {MAX_FIELD_MT} mT, got {field!r}")
        angle = _number(cell("angle_deg"), path, where("angle_deg"), min=-180.0, max=180.0)
        for col, value in zip(COLUMNS, (name, mode, int(rep), field, angle)):
            out[col].append(value)
        line_numbers.append(lineno)

    specimen = np.array(out["specimen"], dtype=object)
    repetition = np.array(out["repetition"], dtype=int)
    field_T = np.array(out["field_mT"]) * 1e-3
    return Ramps(file=str(path), specimen=specimen, mode=np.array(out["mode"], dtype=object),
                 repetition=repetition, field_T=field_T, angle_rad=np.radians(out["angle_deg"]),
                 rising=_rising(specimen, repetition, field_T), line=np.array(line_numbers))


def _number(text, file, key, **bounds):
    """A CSV cell as a checked number (``check_number`` does the bounds and NaN)."""
    try:
        value = float(text) if text else None
    except ValueError:
        value = None
    if value is None:
        raise InputError(file, key, f"must be a number, got {text!r}")
    if bounds.get("integer") and math.isfinite(value) and value.is_integer():
        value = int(value)
    return check_number(value, file, key, **bounds)


def _rising(specimen, repetition, field_T) -> np.ndarray:
    """Up-ramp flag per reading from the field step to its neighbours within its block."""
    rising = np.zeros(len(field_T), dtype=bool)
    blocks: dict[tuple, list[int]] = {}
    for i, key in enumerate(zip(specimen, repetition)):
        blocks.setdefault(key, []).append(i)
    for idx in blocks.values():
        b = field_T[idx]
        step = np.diff(b)
        # a reading's direction is that of the step into it (the first: the step out of it);
        # a repeated field keeps the direction before it
        direction = np.concatenate([step[:1], step]) if len(b) > 1 else np.zeros(1)
        last = 1.0
        for j, d in enumerate(direction):
            if d != 0:
                last = d
            rising[idx[j]] = last > 0
    return rising
