"""``mcr-opt camera-calibrate PATTERN.png... --pattern checkerboard COLSxROWS --square-mm S
--plane-points PLANE.csv --insertion-point-px U V -o CAMERA.toml`` (docs/camera.md)."""

from __future__ import annotations

import re

from ..errors import InputError
from ..fileio import refuse_overwrite


def add_arguments(parser) -> None:
    parser.add_argument("images", nargs="+", metavar="PATTERN.png", help="frames of the calibration pattern")
    parser.add_argument("--pattern", nargs=2, required=True, metavar=("KIND", "COLSxROWS"),
                        help="'checkerboard COLSxROWS', inner corners counted (e.g. checkerboard 9x6)")
    parser.add_argument("--square-mm", type=float, required=True, help="side of one square [mm]")
    parser.add_argument("--plane-points", required=True, metavar="PLANE.csv",
                        help="u_px,v_px,x_mm,y_mm,z_mm: >= 4 marked points on the phantom's plane (base frame)")
    parser.add_argument("--insertion-point-px", type=float, nargs=2, required=True, metavar=("U", "V"),
                        help="the insertion point (base origin) in the frames [px]")
    parser.add_argument("--plane", default="xz", help="base-frame axes spanning the phantom's plane (default xz)")
    parser.add_argument("-o", "--output", required=True, metavar="CAMERA.toml", help="camera file to write")


def parse_pattern(pattern) -> tuple[int, int]:
    kind, size = pattern
    if kind != "checkerboard":
        raise InputError("command line", "--pattern", f"kind must be 'checkerboard', got {kind!r}")
    m = re.fullmatch(r"(\d+)x(\d+)", size)
    if not m or min(int(m.group(1)), int(m.group(2))) < 2:
        raise InputError("command line", "--pattern", f"size must be COLSxROWS inner corners (>= 2 each), got {size!r}")
    return int(m.group(1)), int(m.group(2))


def run(args) -> int:
    import math

    from .calibrate import calibrate, read_image, read_plane_points

    cols, rows = parse_pattern(args.pattern)
    if not (math.isfinite(args.square_mm) and args.square_mm > 0):
        raise InputError("command line", "--square-mm", f"must be > 0, got {args.square_mm}")
    if not all(math.isfinite(v) for v in args.insertion_point_px):
        raise InputError("command line", "--insertion-point-px", "must be two finite numbers")
    refuse_overwrite(args.output, *args.images, args.plane_points, option="-o")
    plane_points = read_plane_points(args.plane_points)
    images = [read_image(p) for p in args.images]
    model = calibrate(images, args.images, cols, rows, args.square_mm, plane_points, args.insertion_point_px,
                      args.plane, args.plane_points)
    w, h = model.image_size_px
    u, v = model.insertion_point_px
    if not (0 <= u < w and 0 <= v < h):
        raise InputError("command line", "--insertion-point-px", f"({u:g}, {v:g}) is outside the {w}x{h} images")
    model.write(args.output)
    i = model.info
    print(f"camera-calibrate: {i['images_used']} of {i['images_given']} images used, reprojection "
          f"{i['reprojection_rms_px']:.3f} px rms; plane from {i['plane_points']} points, residual "
          f"{i['plane_residual_max_mm']:.3f} mm max; {i['mm_per_px']:.4f} mm/px; wrote {args.output}")
    return 0
