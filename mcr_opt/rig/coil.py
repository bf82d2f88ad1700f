"""The Helmholtz coil's linear model, ``B_mT = mT_per_A @ I_A + offset_mT``, and its fit.

World frame = coil frame (docs/conventions.md), so a schedule field maps straight to currents.
The offset holds what the coil adds at zero current (remanence, the lab's background
field); the matrix's off-diagonal terms are the cross-coupling of imperfect coil axes.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import Section, read_toml, toml_value

CSV_COLUMNS = ("I_x_A", "I_y_A", "I_z_A", "B_x_mT", "B_y_mT", "B_z_mT")
# Beyond this the inverse amplifies a teslameter's noise a millionfold: a wrong file.
MAX_CONDITION = 1e6


@dataclass(frozen=True)
class CoilModel:
    """``B_mT = mT_per_A @ I_A + offset_mT`` with its inverse precomputed."""

    mT_per_A: np.ndarray  # (3, 3), column k = field per ampere of supply k
    offset_mT: np.ndarray  # (3,)

    def currents_A(self, field_mT) -> np.ndarray:
        """The supply currents (x, y, z) that produce ``field_mT`` (world = coil frame)."""
        return np.linalg.solve(self.mT_per_A, np.asarray(field_mT, float) - self.offset_mT)

    def field_mT(self, currents_A) -> np.ndarray:
        """The field the coil makes at ``currents_A``."""
        return self.mT_per_A @ np.asarray(currents_A, float) + self.offset_mT


def coil_model(matrix, offset, file, key) -> CoilModel:
    """Build a CoilModel, refusing a (near-)singular matrix by name."""
    matrix = np.array(matrix, float)
    cond = np.linalg.cond(matrix)
    if not np.isfinite(cond) or cond > MAX_CONDITION:
        raise InputError(file, key, f"is singular (condition number {cond:.3g}); "
                                    "the three supplies must drive three independent axes")
    return CoilModel(matrix, np.array(offset, float))


def read_coil_table(sec: Section) -> CoilModel:
    """Read ``mT_per_A`` (required) and ``offset_mT`` (default 0) from a table."""
    matrix = sec.array("mT_per_A", (3, 3), required=True)
    offset = sec.array("offset_mT", (3,), default=[0.0, 0.0, 0.0])
    return coil_model(matrix, offset, sec.file, sec.key("mT_per_A"))


def read_coil_file(path) -> CoilModel:
    """Read a COIL.toml as written by ``mcr-opt coil-fit`` (its ``[fit]`` table is a report)."""
    top = Section(path, read_toml(path))
    coil = top.sub("coil", required=True)
    model = read_coil_table(coil)
    coil.finish()
    top.raw("fit", default=None)  # informative only
    top.finish()
    return model


# ----------------------------------------------------------------------------- fitting
@dataclass(frozen=True)
class CoilFit:
    """A least-squares coil fit and how well it explains the readings."""

    model: CoilModel
    points: int
    rms_error_mT: float  # over all points and axes
    max_error_mT: float  # largest |residual| of any axis
    rms_error_per_axis_mT: np.ndarray
    r_squared_per_axis: np.ndarray
    mT_per_A_stderr: np.ndarray  # (3, 3) one standard error per coefficient
    offset_mT_stderr: np.ndarray
    condition_number: float


def read_measurements(path) -> tuple[np.ndarray, np.ndarray]:
    """Read MEASUREMENTS.csv: currents (n, 3) in A and fields (n, 3) in mT.

    The six columns of :data:`CSV_COLUMNS` must be present (any order, other columns
    ignored); every value must be a finite number.
    """
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except FileNotFoundError:
        raise InputError(path, None, "file not found") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(path, None, f"cannot read: {exc}") from None
    rows = [r for r in rows if any(cell.strip() for cell in r)]
    if not rows:
        raise InputError(path, None, "is empty; needs a header " + ",".join(CSV_COLUMNS))
    header = [h.strip() for h in rows[0]]
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
        raise InputError(path, "line 1", f"missing column(s) {', '.join(missing)}")
    index = [header.index(c) for c in CSV_COLUMNS]
    values = []
    for line_no, row in enumerate(rows[1:], start=2):
        out = []
        for col, i in zip(CSV_COLUMNS, index):
            cell = row[i].strip() if i < len(row) else ""
            try:
                v = float(cell)
            except ValueError:
                raise InputError(path, f"line {line_no}, {col}", f"must be a number, got {cell!r}") from None
            if not np.isfinite(v):
                raise InputError(path, f"line {line_no}, {col}", f"must be finite, got {cell!r}")
            out.append(v)
        values.append(out)
    data = np.array(values, float).reshape(-1, 6)
    return data[:, :3], data[:, 3:]


def fit_coil(currents_A, fields_mT, file="measurements") -> CoilFit:
    """Least-squares fit of matrix and offset: each field axis is affine in the currents.

    Needs at least 5 readings whose currents span all three supplies (4 unknowns per
    axis, one spare degree of freedom for the error estimate).
    """
    currents_A = np.asarray(currents_A, float)
    fields_mT = np.asarray(fields_mT, float)
    n = len(currents_A)
    if n < 5:
        raise InputError(file, None, f"needs at least 5 readings, got {n}")
    design = np.column_stack([currents_A, np.ones(n)])  # unknowns: 3 columns of M, offset
    if np.linalg.matrix_rank(design) < 4:
        raise InputError(file, None, "the currents do not vary all three supplies independently; "
                                     "the matrix cannot be determined")
    coef, *_ = np.linalg.lstsq(design, fields_mT, rcond=None)  # (4, 3)
    matrix, offset = coef[:3].T, coef[3]
    residual = fields_mT - design @ coef
    dof = n - 4
    sigma2 = (residual ** 2).sum(axis=0) / dof  # per field axis
    cov_unit = np.linalg.inv(design.T @ design)
    stderr = np.sqrt(np.outer(np.diag(cov_unit), sigma2))  # (4, 3)
    spread = ((fields_mT - fields_mT.mean(axis=0)) ** 2).sum(axis=0)
    r2 = 1 - (residual ** 2).sum(axis=0) / np.where(spread > 0, spread, np.inf)
    model = coil_model(matrix, offset, file, None)
    return CoilFit(model=model, points=n,
                   rms_error_mT=float(np.sqrt(np.mean(residual ** 2))),
                   max_error_mT=float(np.abs(residual).max()),
                   rms_error_per_axis_mT=np.sqrt(np.mean(residual ** 2, axis=0)),
                   r_squared_per_axis=r2,
                   mT_per_A_stderr=stderr[:3].T, offset_mT_stderr=stderr[3],
                   condition_number=float(np.linalg.cond(matrix)))


def coil_toml(fit: CoilFit, source: str) -> str:
    """The text of a COIL.toml: ``[coil]`` is what a rig file reads, ``[fit]`` the report."""
    def matrix(key, m):  # one row a line, aligned under the first
        pad = ",\n" + " " * (len(key) + 4)
        return f"{key} = [" + pad.join(toml_value(r) for r in np.round(m, 6).tolist()) + "]"

    return (
        f"# written by mcr-opt coil-fit from {source}\n"
        "# B_mT = mT_per_A @ [I_x, I_y, I_z]_A + offset_mT (world = coil frame)\n"
        "[coil]\n"
        f"{matrix('mT_per_A', fit.model.mT_per_A)}\n"
        f"offset_mT = {toml_value(np.round(fit.model.offset_mT, 6))}\n"
        "\n[fit]\n"
        f"source = {toml_value(source)}\n"
        f"points = {fit.points}\n"
        f"rms_error_mT = {toml_value(round(fit.rms_error_mT, 6))}\n"
        f"max_error_mT = {toml_value(round(fit.max_error_mT, 6))}\n"
        f"rms_error_per_axis_mT = {toml_value(np.round(fit.rms_error_per_axis_mT, 6))}\n"
        f"r_squared_per_axis = {toml_value(np.round(fit.r_squared_per_axis, 8))}\n"
        f"{matrix('mT_per_A_stderr', fit.mT_per_A_stderr)}\n"
        f"offset_mT_stderr = {toml_value(np.round(fit.offset_mT_stderr, 6))}\n"
        f"condition_number = {toml_value(round(fit.condition_number, 6))}\n"
    )
