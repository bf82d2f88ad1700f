"""``mcr-opt tray SOLUTION.json -o TRAY.stl``: the magnetizing tray of a design (docs/as_built.md)."""

from __future__ import annotations

import numpy as np

from ..errors import InputError


def add_arguments(p) -> None:
    p.add_argument("solution", metavar="SOLUTION.json", help="the design whose links the tray holds")
    p.add_argument("-o", "--out", required=True, metavar="TRAY.stl", help="the tray, a closed solid in mm")


def run(args) -> int:
    from ..fileio import atomic_write_bytes, refuse_overwrite
    from ..solution import load_solution
    from .tray import tray_mesh

    refuse_overwrite(args.out, args.solution, option="-o")
    sol = load_solution(args.solution)
    if sol.diameter_m is None:
        raise InputError(args.solution, "robot.diameter_m", "is required: the slots are the links' section")
    m = np.asarray(sol.moments_body_Am2, dtype=float)
    if np.any(np.linalg.norm(m, axis=1) <= 0):
        raise InputError(args.solution, "robot.magnetization_Am2", "every link needs a direction to be held at")
    mesh, poses = tray_mesh(m, sol.link_length_m * 1e3, sol.diameter_m * 1e3)
    if not mesh.is_watertight or mesh.volume <= 0:
        raise RuntimeError("the tray did not come out as one closed solid")
    atomic_write_bytes(args.out, mesh.export(file_type="stl"))
    for p in poses:
        print(f"link {p.index}: axis {p.alpha_deg:.1f} deg from the field (+Z), distal end towards "
              f"{'+X' if p.axis[0] >= 0 else '-X'}; its body {p.groove_side} line in the groove "
              f"(body +x along {np.round(p.roll, 3).tolist()})")
    ext = mesh.extents
    print(f"tray {ext[0]:.1f} x {ext[1]:.1f} x {ext[2]:.1f} mm, {len(poses)} slots; wrote {args.out}")
    return 0
