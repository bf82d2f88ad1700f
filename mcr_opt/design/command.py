"""``mcr-opt solve PROBLEM.toml -o OUTDIR``: design, verify by replay, write, report."""

from __future__ import annotations

import sys
from pathlib import Path

from ..fileio import OutputFolder, atomic_write_text
from .fields import SELECTABLE
from .formulations import FORMULATIONS

# what OUTDIR may hold: a folder of these only is replaced as a whole by the next solve
OUTPUT_FILES = ("solution.json", "report.txt", "*.png")


def add_arguments(p):
    p.add_argument("problem", metavar="PROBLEM.toml", help="problem file (docs/file-formats.md)")
    p.add_argument("-o", "--out", metavar="OUTDIR", required=True,
                   help="folder for solution.json, the figures and report.txt")
    p.add_argument("--formulation", choices=list(FORMULATIONS), help="override [solver] formulation")
    p.add_argument("--field", choices=SELECTABLE,
                   dest="field_parametrization",
                   help="override [field] parametrization: one field per design step (steps) "
                        "or every schedule row free (rows)")
    p.add_argument("--starts", type=int, help="override [solver] starts")
    p.add_argument("--seed", type=int, help="override [solver] seed")
    p.add_argument("--max-evaluations", type=int,
                   help="override [solver] max_evaluations (per start: IPOPT iterations for "
                        "insertion, replays for least_squares)")
    p.add_argument("--workers", type=int, help="processes for the multistart (default: one per core)")
    p.add_argument("--no-robust", action="store_true",
                   help="ignore the problem's [robust] table: a nominal design (faster; still checked "
                        "against the rig errors afterwards)")
    p.add_argument("--retract", action="store_true",
                   help="also design the retraction's fields (the magnetization fixed) and write them "
                        "as the solution's `retraction` (docs/design.md, Retraction)")
    p.add_argument("--as-built", metavar="ASBUILT.toml", default=None,
                   help="design the fields for this identified robot (mcr-opt identify): its moments kept, "
                        "robust to what is still uncertain of them (docs/as_built.md)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def run(args) -> int:
    from ..errors import InputError
    from ..problem_reader import load_problem
    from .outcome import design_problem

    for name, least in (("starts", 1), ("workers", 0), ("max_evaluations", 1)):
        value = getattr(args, name)
        if value is not None and value < least:
            raise InputError(f"--{name.replace('_', '-')}", None, f"must be >= {least}, got {value}")
    if args.seed is not None and args.seed < 0:
        raise InputError("--seed", None, f"must be >= 0, got {args.seed}")
    problem = load_problem(args.problem, {"formulation": args.formulation, "starts": args.starts,
                                          "seed": args.seed, "workers": args.workers,
                                          "max_evaluations": args.max_evaluations,
                                          "field_parametrization": args.field_parametrization})
    if args.as_built:
        from ..as_built.design import for_the_robot_as_built

        problem = for_the_robot_as_built(problem, args.as_built)
    flags = {"formulation": "--formulation", "field_parametrization": "--field"}
    flags = {k: v for k, v in flags.items() if getattr(args, k, None)}
    out = Path(args.out)
    # checked now, before the long computation: a file in the way, foreign files in
    # the folder or an unwritable parent are refused at once (exit 2)
    folder = OutputFolder(out, owned=OUTPUT_FILES)
    from .multistart import Stopped

    try:
        done = design_problem(problem, robust=not args.no_robust, retract=args.retract,
                      progress=False if args.no_progress else "auto", flags=flags)
    except Stopped as stop:
        print(f"mcr-opt solve: stopped by {stop.signal.name}; workers ended, {out} untouched", file=sys.stderr)
        return 128 + stop.signal.value
    # every file goes into a hidden staging folder that replaces OUTDIR only when all are
    # written: a failure (or a kill) part-way leaves the previous solution intact
    solution = done.solution
    if args.as_built:  # which robot the fields are for
        solution = solution.replace(design={**solution.design, "as_built": str(args.as_built)})
    with folder.staging() as tmp:
        solution.save(tmp / "solution.json")
        atomic_write_text(tmp / "report.txt", done.report + "\n")
        if not args.no_figures:
            write_figures(done, tmp)
    print(done.report)
    print(f"wrote {out / 'solution.json'}")
    return 0


def write_figures(done, folder: Path) -> None:
    """shapes.png, magnetization.png, fields.png (and ramp.png) of a finished design."""
    from . import figures
    from .paths import path_points_world

    problem, best = done.problem, done.best
    robot = problem.robot
    figures.shapes_figure(path_points_world(problem), best.replay, robot.link_length_m, robot.n_links,
                          folder / "shapes.png", f"{problem.name} ({problem.formulation}): "
                          f"mean error {best.replay.mean_spatial_error_mm:.2f} mm")
    figures.magnetization_figure(best.directions, robot.link_length_m, folder / "magnetization.png",
                                 f"{problem.name}: magnetization ({problem.profile})")
    figures.fields_figure(best.schedule, robot.link_length_m, problem.max_field_T, folder / "fields.png",
                          f"{problem.name}: schedule")
    if problem.report is not None:
        figures.ramp_figure(done.solution.document["ramp_report"], folder / "ramp.png")
