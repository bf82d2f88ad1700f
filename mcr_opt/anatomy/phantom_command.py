"""``mcr-opt phantom PROBLEM.toml -o PHANTOM.stl [--depth-mm D] [--base-mm B]`` (docs/anatomy.md)."""

from __future__ import annotations

import math
from pathlib import Path

from ..errors import InputError
from ..fileio import atomic_write_bytes, refuse_overwrite


def add_arguments(parser) -> None:
    parser.add_argument("problem", metavar="PROBLEM.toml", help="a problem file with a [lumen] table")
    parser.add_argument("-o", "--output", required=True, metavar="PHANTOM.stl", help="output: the mold (STL, mm)")
    parser.add_argument("--depth-mm", type=float, default=None,
                        help="planar lumen: the channel's depth across the path plane (default: the lumen's "
                             "largest diameter; the paper's imprint: 20)")
    parser.add_argument("--base-mm", type=float, default=None,
                        help="base plate thickness (planar, default 3) or entry flange (3-D, default 0: none)")


def run(args) -> int:
    from ..problem_reader import load_problem
    from .phantom import build_phantom

    out = Path(args.output)
    refuse_overwrite(out, args.problem, option="-o")
    if out.suffix.lower() != ".stl":
        raise InputError("-o", None, f"the phantom is written as STL; name a .stl file, got {out.name!r}")
    for flag, value, lo in (("--depth-mm", args.depth_mm, 0.1), ("--base-mm", args.base_mm, 0.0)):
        if value is not None and not (math.isfinite(value) and lo <= value <= 500.0):
            raise InputError(flag, None, f"must be {lo:g} .. 500, got {value:g}")
    problem = load_problem(args.problem, check_solver_options=False)
    solid, info = build_phantom(problem, args.depth_mm, args.base_mm)
    atomic_write_bytes(out, solid.export(file_type="stl"))
    lo, hi = info["bounds_mm"]
    depth = "" if info["depth_mm"] is None else f", channel depth {info['depth_mm']:g} mm"
    print(f"{args.problem}: {info['kind']} mold{depth}, base {info['base_mm']:g} mm, lumen continued "
          f"{info['extend_mm']:g} mm past both ends; closed solid of {info['faces']} triangles, "
          f"{info['volume_mm3']:.0f} mm^3, within [{lo[0]:.1f}, {hi[0]:.1f}] x [{lo[1]:.1f}, {hi[1]:.1f}] x "
          f"[{lo[2]:.1f}, {hi[2]:.1f}] mm (base frame)")
    print(f"wrote {out}")
    return 0
