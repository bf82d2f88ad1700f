"""``mcr-opt coil-fit MEASUREMENTS.csv -o COIL.toml``: fit the coil's mT/A matrix and offset."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import atomic_write_text, check_input_size, refuse_overwrite
from .coil import CSV_COLUMNS, coil_toml, fit_coil, read_measurements

# Ranges of a teslameter session on a real rig: supplies of tens of amperes, fields of
# tens of mT; a value beyond these is a unit slip (A vs mA, T vs mT) or a wrong column.
MAX_CURRENT_A = 1000.0
MAX_FIELD_MT = 1000.0
MAX_READINGS = 100_000


def add_arguments(parser) -> None:
    parser.add_argument("measurements", metavar="MEASUREMENTS.csv",
                        help="teslameter readings: I_x_A,I_y_A,I_z_A,B_x_mT,B_y_mT,B_z_mT")
    parser.add_argument("-o", "--output", required=True, metavar="COIL.toml", help="coil file to write")


def check_measurements(currents_A: np.ndarray, fields_mT: np.ndarray, file) -> None:
    """Refuse readings out of a real rig's range, naming the line (header = line 1) and column.

    Line numbers assume no blank lines before the row (the reader drops blank lines), so
    they are exact for the usual file and a close pointer otherwise.
    """
    if len(currents_A) > MAX_READINGS:
        raise InputError(file, None, f"{len(currents_A)} readings; at most {MAX_READINGS}")
    for values, cols, limit, unit in ((currents_A, CSV_COLUMNS[:3], MAX_CURRENT_A, "A"),
                                      (fields_mT, CSV_COLUMNS[3:], MAX_FIELD_MT, "mT")):
        bad = np.argwhere(np.abs(values) > limit)
        if len(bad):
            r, c = (int(x) for x in bad[0])
            raise InputError(file, f"line {r + 2}, {cols[c]}",
                             f"{values[r, c]:g} {unit} is beyond +-{limit:g} {unit}")


def run(args) -> int:
    refuse_overwrite(args.output, args.measurements, option="-o")
    check_input_size(args.measurements)
    currents, fields = read_measurements(args.measurements)
    check_measurements(currents, fields, args.measurements)
    fit = fit_coil(currents, fields, args.measurements)
    atomic_write_text(args.output, coil_toml(fit, Path(args.measurements).name))
    print(f"mcr-opt coil-fit: {fit.points} readings -> {args.output}")
    print(f"  mT_per_A  = {np.round(fit.model.mT_per_A, 4).tolist()}")
    print(f"  offset_mT = {np.round(fit.model.offset_mT, 4).tolist()}")
    print(f"  fit error: rms {fit.rms_error_mT:.4g} mT, max {fit.max_error_mT:.4g} mT; "
          f"per axis rms {np.round(fit.rms_error_per_axis_mT, 4).tolist()} mT; "
          f"R^2 {np.round(fit.r_squared_per_axis, 6).tolist()}; "
          f"condition number {fit.condition_number:.3g}")
    return 0
