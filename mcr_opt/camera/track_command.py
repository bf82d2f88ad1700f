"""``mcr-opt track FRAME.png [FRAME2.png ...] --camera CAMERA.toml -o POINTS.csv`` (docs/camera.md).

Writes ``frame,x_mm,y_mm,z_mm`` for every frame it can read (``frame`` is the frame's
0-based index on the command line), the centerline every 1 mm of arc from the insertion
point; a frame it cannot read is named on stderr with the reason and has no rows. Exit 2
when no frame could be read.
"""

from __future__ import annotations

import sys

from ..errors import InputError
from ..fileio import atomic_write_text, refuse_overwrite


def add_arguments(parser) -> None:
    parser.add_argument("frames", nargs="+", metavar="FRAME.png", help="top-view frames")
    parser.add_argument("--camera", required=True, metavar="CAMERA.toml", help="written by mcr-opt camera-calibrate")
    parser.add_argument("-o", "--output", required=True, metavar="POINTS.csv", help="centerlines to write")


def points_csv(rows) -> str:
    """``frame,x_mm,y_mm,z_mm`` text of (frame index, (n, 3) points) pairs."""
    lines = ["frame,x_mm,y_mm,z_mm"]
    for k, pts in rows:
        lines += [f"{k},{x:.4f},{y:.4f},{z:.4f}" for x, y, z in pts]
    return "\n".join(lines) + "\n"


def run(args) -> int:
    from .calibrate import read_image
    from .model import read_camera
    from .track import FrameTracker

    refuse_overwrite(args.output, *args.frames, args.camera, option="-o")
    tracker = FrameTracker(read_camera(args.camera))
    rows, refused = [], 0
    for k, path in enumerate(args.frames):
        try:
            image = read_image(path)
        except InputError as exc:
            print(f"mcr-opt track: frame {k}: {exc}", file=sys.stderr)
            refused += 1
            continue
        result = tracker.track(image)
        if not result.ok:
            print(f"mcr-opt track: frame {k}: {path}: refused: {result.reason}", file=sys.stderr)
            refused += 1
            continue
        rows.append((k, result.points_mm))
    if not rows:
        raise InputError(args.frames[0] if len(args.frames) == 1 else "command line", None,
                         f"no frame could be read ({refused} refused)")
    atomic_write_text(args.output, points_csv(rows))
    print(f"track: {len(rows)} of {len(args.frames)} frames read; wrote {args.output}")
    return 0
