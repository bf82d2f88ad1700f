"""``mcr-opt coil-fit MEASUREMENTS.csv -o COIL.toml``: fit the coil's mT/A matrix and offset;
or ``mcr-opt coil-fit --rig RIG.toml --measure -o COIL.toml``: take the readings first, with
the rig's supplies and its ``[teslameter]`` (docs/rig.md, ``coil-fit``)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import atomic_write_text, check_input_size, refuse_overwrite
from .coil import CSV_COLUMNS, coil_toml, fit_coil, read_measurements
from .transport import RigFault, Stopped

# Ranges of a teslameter session on a real rig: supplies of tens of amperes, fields of
# tens of mT; a value beyond these is a unit slip (A vs mA, T vs mT) or a wrong column.
MAX_CURRENT_A = 1000.0
MAX_FIELD_MT = 1000.0
MAX_READINGS = 100_000


def add_arguments(parser) -> None:
    parser.add_argument("measurements", metavar="MEASUREMENTS.csv", nargs="?",
                        help="teslameter readings: I_x_A,I_y_A,I_z_A,B_x_mT,B_y_mT,B_z_mT")
    parser.add_argument("-o", "--output", required=True, metavar="COIL.toml", help="coil file to write")
    parser.add_argument("--rig", metavar="RIG.toml", help="with --measure: the rig whose supplies and "
                        "[teslameter] (three-axis) take the readings")
    parser.add_argument("--measure", action="store_true",
                        help="step the supplies through a pattern and read the teslameter (needs --rig)")
    parser.add_argument("--level-A", type=float, default=None, metavar="A",
                        help="largest current of the pattern, every axis (default: half of max_current_A)")
    parser.add_argument("--settle-s", type=float, default=0.5, metavar="S",
                        help="wait after each point before reading (default 0.5 s)")
    parser.add_argument("--csv", metavar="MEASUREMENTS.csv",
                        help="with --measure: where to keep the readings (default: beside COIL.toml)")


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


def measure_readings(args):
    """Take the readings with the rig (``--measure``); write them to the CSV; return its path."""
    from .coil_measure import check_pattern, current_pattern, measure
    from .config import read_rig

    if args.measurements is not None:
        raise InputError("command line", "--measure", "give either MEASUREMENTS.csv or --rig RIG.toml --measure")
    if args.rig is None:
        raise InputError("command line", "--measure", "needs --rig RIG.toml")
    rig = read_rig(args.rig)
    if rig.teslameter is None:
        raise InputError(args.rig, "teslameter", "is required by coil-fit --measure")
    if not 0 < args.settle_s <= 60:
        raise InputError("command line", "--settle-s", f"must be in (0, 60], got {args.settle_s}")
    level = rig.max_current_A / 2 if args.level_A is None else np.full(3, args.level_A)
    if not np.all(np.isfinite(level)) or np.any(level <= 0):
        raise InputError("command line", "--level-A", f"must be > 0, got {args.level_A}")
    points = current_pattern(level)
    check_pattern(points, rig, "--level-A")  # before any port opens
    csv_path = Path(args.csv) if args.csv else Path(args.output).with_name(Path(args.output).stem + "_measurements.csv")
    refuse_overwrite(csv_path, args.rig, rig.coil_file, option="--csv")
    refuse_overwrite(args.output, args.rig, rig.coil_file, csv_path, option="-o")
    print(f"mcr-opt coil-fit: {len(points)} points up to {np.round(level, 3).tolist()} A on {args.rig}", flush=True)
    currents, fields = measure(rig, points, args.settle_s)
    lines = [",".join(CSV_COLUMNS)] + [",".join(f"{v:.6g}" for v in (*i, *b)) for i, b in zip(currents, fields)]
    atomic_write_text(csv_path, "\n".join(lines) + "\n")
    return str(csv_path)


def run(args) -> int:
    if args.measure:
        try:
            args.measurements = measure_readings(args)
        except RigFault as exc:
            print(f"mcr-opt coil-fit: {exc}", file=sys.stderr)
            return 1
        except Stopped as exc:
            print(f"mcr-opt coil-fit: {exc}; coils zeroed and off", file=sys.stderr)
            return 128 + exc.signum
    elif args.measurements is None:
        raise InputError("command line", "MEASUREMENTS.csv", "is required (or --rig RIG.toml --measure)")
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
