"""``mcr-opt centerline ANATOMY.stl --start X Y Z --end X Y Z -o CENTERLINE.csv`` (docs/anatomy.md)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import atomic_write_text, refuse_overwrite, toml_value
from .centerline import DEFAULT_SMOOTHING, DEFAULT_STEP_MM, MAX_STEP_MM

COLUMNS = ("x_mm", "y_mm", "z_mm", "radius_mm")


def add_arguments(parser) -> None:
    parser.add_argument("mesh", metavar="ANATOMY.stl", help="closed duct surface (STL or OBJ, mm)")
    parser.add_argument("--start", type=float, nargs=3, required=True, metavar=("X", "Y", "Z"),
                        help="the centerline starts at its point nearest this one (mm, mesh frame)")
    parser.add_argument("--end", type=float, nargs=3, required=True, metavar=("X", "Y", "Z"),
                        help="the centerline ends at its point nearest this one (mm, mesh frame)")
    parser.add_argument("-o", "--output", required=True, metavar="CENTERLINE.csv",
                        help="output: x_mm,y_mm,z_mm,radius_mm")
    parser.add_argument("--step-mm", type=float, default=DEFAULT_STEP_MM,
                        help=f"arc step between rows (default {DEFAULT_STEP_MM}, at most {MAX_STEP_MM})")
    parser.add_argument("--pitch-mm", type=float, default=None,
                        help="voxel pitch of the route search (default: the duct's radius / 8)")
    parser.add_argument("--smooth", type=int, default=DEFAULT_SMOOTHING, metavar="N",
                        help=f"Taubin smoothing iterations on the surface first (default {DEFAULT_SMOOTHING}; 0: none)")
    parser.add_argument("--base-frame", action="store_true",
                        help="write the rows in the robot's base frame at the start point (default: mesh frame)")


def run(args) -> int:
    from .centerline import extract_centerline
    from .frame import base_frame, to_base
    from .mesh import read_surface

    out = Path(args.output)
    refuse_overwrite(out, args.mesh, option="-o")
    for flag, value in (("--start", args.start), ("--end", args.end)):
        if not all(math.isfinite(v) and abs(v) <= 1e4 for v in value):
            raise InputError(flag, None, f"must be three finite coordinates within +-10000 mm, got {value}")
    if not (math.isfinite(args.step_mm) and 0.01 <= args.step_mm <= MAX_STEP_MM):
        raise InputError("--step-mm", None, f"must be 0.01 .. {MAX_STEP_MM}, got {args.step_mm:g}")
    if args.pitch_mm is not None and not (math.isfinite(args.pitch_mm) and 0.01 <= args.pitch_mm <= 5.0):
        raise InputError("--pitch-mm", None, f"must be 0.01 .. 5, got {args.pitch_mm:g}")
    if not 0 <= args.smooth <= 500:
        raise InputError("--smooth", None, f"must be 0 .. 500, got {args.smooth}")
    mesh = read_surface(args.mesh)
    line = extract_centerline(mesh, args.start, args.end, step_mm=args.step_mm, pitch_mm=args.pitch_mm,
                              smoothing=args.smooth, source=args.mesh)
    origin, rotation = base_frame(line.points_mm)
    points = to_base(line.points_mm, origin, rotation) if args.base_frame else line.points_mm
    atomic_write_text(out, centerline_csv(points, line.radius_mm))
    rep = line.report
    print(f"{args.mesh}: {rep['points']} points, {rep['length_mm']:.2f} mm of centerline every "
          f"<= {rep['step_mm']:.3f} mm; radius {rep['radius_min_mm']:.3f} mm at its narrowest (arc "
          f"{rep['radius_min_arc_mm']:.2f} mm) .. {rep['radius_max_mm']:.3f} mm; start and end "
          f"{rep['start_offset_mm']:.2f} and {rep['end_offset_mm']:.2f} mm from the points given; "
          f"{rep['time_s']:.1f} s")
    print("base frame at the start point (mesh <- base; p_mesh = origin + rotation @ p_base):")
    print("[base_frame]")
    print(f"origin_mm = {toml_value([round(float(v), 6) for v in origin])}")
    print(f"rotation = {toml_value([[round(float(v), 9) for v in row] for row in rotation])}")
    print(f"wrote {out} ({'base' if args.base_frame else 'mesh'} frame)")
    return 0


def centerline_csv(points_mm, radius_mm) -> str:
    rows = [",".join(COLUMNS)]
    rows += [f"{p[0]:.5f},{p[1]:.5f},{p[2]:.5f},{r:.5f}" for p, r in zip(np.asarray(points_mm), radius_mm)]
    return "\n".join(rows) + "\n"
