"""``mcr-opt plan CENTERLINE.csv ... -o PATH.toml``: a centerline to the ``[path]`` table."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import atomic_write_text, refuse_overwrite, toml_value
from ..problem import DIAMETER_MM, LINK_LENGTH_MM, MODULI_KPA, N_LINKS
from ..robot import Robot


def add_arguments(parser) -> None:
    parser.add_argument("centerline", metavar="CENTERLINE.csv",
                        help="point cloud with columns x_mm,y_mm,z_mm in the base frame")
    parser.add_argument("--links", type=int, metavar="N", help="number of links")
    parser.add_argument("--link-length-mm", type=float, metavar="L", help="link length [mm]")
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--moduli-kPa", type=float, nargs=3, metavar=("EX", "EY", "EZ"),
                     help="pseudo-moduli [kPa] for the strain energy")
    src.add_argument("--problem", metavar="P.toml",
                     help="take links, link length, diameter and moduli from a problem file")
    parser.add_argument("--diameter-mm", type=float, default=None,
                        help="outer diameter [mm] with --moduli-kPa (default 2; scales the energy only)")
    parser.add_argument("-o", "--output", required=True, metavar="PATH.toml",
                        help="output: a [path] table to paste into a problem file")
    parser.add_argument("--figure", metavar="PATH", help="figure (default: path.png next to the output)")


def run(args) -> int:
    out = Path(args.output)
    figure = Path(args.figure) if args.figure else out.parent / "path.png"
    # neither output may replace an input (or the other output), checked before planning
    refuse_overwrite(out, args.centerline, args.problem, option="-o")
    refuse_overwrite(figure, args.centerline, args.problem, out, option="--figure")
    robot = _robot(args)
    from .figure import plot_plan
    from .planner import plan_from_csv

    result = plan_from_csv(args.centerline, robot.n_links, robot.link_length_m, robot.joint_stiffness)
    atomic_write_text(out, path_toml(result, robot))
    plot_plan(result, figure)
    print(report_table(result))
    print(f"wrote {out} and {figure}")
    return 0


def _robot(args) -> Robot:
    """The robot from --problem, or from --links/--link-length-mm/--moduli-kPa."""
    if args.problem:
        from ..calibration.material import load_material_moduli
        from ..problem import read_robot

        base = read_robot(args.problem, load_material_moduli)
        if args.diameter_mm is not None:
            raise InputError("--diameter-mm", None, "comes from the problem file with --problem")
        n = base.n_links if args.links is None else args.links
        l_mm = base.link_length_m * 1e3 if args.link_length_mm is None else args.link_length_mm
        d_mm, moduli = base.diameter_m * 1e3, base.moduli_Pa
    else:
        if args.links is None or args.link_length_mm is None:
            raise InputError("--links" if args.links is None else "--link-length-mm", None,
                             "is required unless --problem gives it")
        n, l_mm = args.links, args.link_length_mm
        d_mm = 2.0 if args.diameter_mm is None else args.diameter_mm
        moduli = [x * 1e3 for x in args.moduli_kPa]
        for x in args.moduli_kPa:
            _in_range("--moduli-kPa", x, MODULI_KPA)
        _in_range("--diameter-mm", d_mm, DIAMETER_MM)
    if not N_LINKS[0] <= n <= N_LINKS[1]:
        raise InputError("--links", None, f"must be an integer {N_LINKS[0]}..{N_LINKS[1]}, got {n}")
    _in_range("--link-length-mm", l_mm, LINK_LENGTH_MM)
    return Robot(int(n), l_mm * 1e-3, d_mm * 1e-3, 0.0, 1.0, tuple(float(x) for x in moduli))


def _in_range(flag: str, value: float, bounds) -> None:
    """The problem file's range for the same quantity (mcr_opt.problem), by flag."""
    lo, hi = bounds
    if not (math.isfinite(value) and lo <= value <= hi):
        raise InputError(flag, None, f"must be {lo:g} .. {hi:g}, got {value:g}")


def report_table(result) -> str:
    """The per-link-end fit report as a text table (also written as TOML comments)."""
    rep = result.report()
    lines = [f"centerline {rep['centerline']}: {rep['n_points']} points, fitted curve "
             f"{rep['curve_length_mm']:.2f} mm, residual RMS {rep['residual_rms_mm']:.3f} mm "
             f"(max {rep['residual_max_mm']:.3f}), effective dof {rep['effective_dof']:.1f}",
             " end   x_mm     y_mm     z_mm   to_curve  nearest  fit_offset  chord_mm  arc_mm"
             "   qx_deg   qy_deg   qz_deg"]
    for e in rep["link_ends"]:
        i = e["index"]
        q = result.joint_angles_deg[i - 1] if i else (math.nan,) * 3
        off = "     -" if e["fit_offset_mm"] is None else f"{e['fit_offset_mm']:6.3f}"
        qtxt = "" if not i else f" {q[0]:8.3f} {q[1]:8.3f} {q[2]:8.3f}"
        lines.append(f"{i:4d} {e['point_mm'][0]:8.3f} {e['point_mm'][1]:8.3f} {e['point_mm'][2]:8.3f}"
                     f"   {e['curve_distance_mm']:6.3f}   {e['nearest_point_mm']:6.3f}    {off}"
                     f"   {e['chord_mm']:7.4f}  {e['arc_mm']:6.3f}{qtxt}")
    lines.append(f"max twist {rep['max_twist_deg']:.2e} deg, strain energy {rep['strain_energy_J']:.3e} J, "
                 f"chain vs link ends {rep['chain_error_mm']:.1e} mm, planned in {rep['time_s']:.2f} s")
    return "\n".join(lines)


def path_toml(result, robot: Robot) -> str:
    """A ``[path]`` table (pasteable into a problem file); the report goes in comments."""
    rows = np.round(result.joint_angles_deg, 6) + 0.0  # + 0.0 turns -0.0 into 0.0
    k = robot.joint_stiffness
    head = [f"# mcr-opt plan {result.source}",
            f"# {robot.n_links} links of {robot.link_length_m * 1e3:g} mm, "
            f"moduli_kPa = {toml_value([x / 1e3 for x in robot.moduli_Pa])}, "
            f"diameter_mm = {robot.diameter_m * 1e3:g}",
            f"# joint stiffness k = {toml_value([float(f'{x:.6g}') for x in k])} N m/rad; "
            "twist about each link axis chosen for minimum 1/2 Q^T K Q",
            "#"]
    head += ["# " + line for line in report_table(result).splitlines()]
    body = ["[path]", "joint_angles_deg = ["]
    body += [f"  {toml_value([float(x) for x in row])}," for row in rows]
    body += ["]"]
    return "\n".join(head + ["#"] + body) + "\n"
