"""``mcr-opt characterize SOLUTION.json -o CHAR.json [--problem PROBLEM.toml]``: a schedule,
in the solution format, that makes the robot as built identifiable (docs/as_built.md)."""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError

DEFAULT_MAX_FIELD_MT = 30.0  # the problem files' default [field] max_mT


def add_arguments(p) -> None:
    p.add_argument("solution", metavar="SOLUTION.json", help="the design whose robot is to be characterized")
    p.add_argument("-o", "--out", required=True, metavar="CHAR.json", help="the characterization, a solution file")
    p.add_argument("--problem", metavar="PROBLEM.toml", default=None,
                   help="take the field limit and the change per row from this problem's [field] "
                        f"(default {DEFAULT_MAX_FIELD_MT:g} mT per axis and the problem files' default change)")
    p.add_argument("--noise-mm", type=float, default=0.2, metavar="MM", help="the tracker's noise (default 0.2 mm)")
    p.add_argument("--probes-per-depth", type=int, default=2, metavar="K",
                   help="probes at each whole-link depth at most (default 2)")


def run(args) -> int:
    from ..fileio import refuse_overwrite
    from ..problem import DEFAULT_MAX_CHANGE_MT_PER_ROW
    from ..replay.chain import design_from_solution, replay
    from ..solution import load_solution
    from .characterize import characterize
    from .identify import Priors

    if not (math.isfinite(args.noise_mm) and 0 < args.noise_mm <= 10):
        raise InputError("--noise-mm", None, f"must be in (0, 10], got {args.noise_mm}")
    if not 1 <= args.probes_per_depth <= 10:
        raise InputError("--probes-per-depth", None, f"must be 1..10, got {args.probes_per_depth}")
    refuse_overwrite(args.out, args.solution, args.problem, option="-o")
    sol = load_solution(args.solution)
    max_field, max_change = DEFAULT_MAX_FIELD_MT * 1e-3, DEFAULT_MAX_CHANGE_MT_PER_ROW * 1e-3
    if args.problem:
        from ..problem_reader import load_problem

        problem = load_problem(args.problem, check_solver_options=False)
        if problem.robot.n_links != sol.n_links:
            raise InputError(args.problem, "robot.n_links", f"is {problem.robot.n_links}; the solution's robot has "
                             f"{sol.n_links}")
        max_field, max_change = problem.max_field_T, problem.max_field_change_T
    design = design_from_solution(sol)[0]
    if np.any(np.linalg.norm(design.moments_body_Am2, axis=1) <= 0):
        raise InputError(args.solution, "robot.magnetization_Am2", "every link needs a designed moment to identify")
    if np.max(np.abs([B for _, B in sol.schedule])) > max_field + 1e-12:
        raise InputError(args.solution, "schedule", f"already exceeds the field limit {max_field * 1e3:g} mT per axis")
    result = characterize(sol, design, max_field_T=max_field, max_change_T=max_change, noise_mm=args.noise_mm,
                          priors=Priors(), lumen=sol.lumen)
    check = replay(design, result.schedule, 10, sol.path_points_m)
    report = {"probes": result.probes, "rows": len(result.schedule), "design_rows": len(sol.schedule),
              "noise_mm": args.noise_mm, "log_det_information_gain": result.log_det_gain,
              "sigma_design": result.sigma_design.tolist(), "sigma_characterized": result.sigma_characterized.tolist(),
              "max_field_mT": max_field * 1e3, "max_change_mT_per_row": max_change * 1e3}
    metrics = {**dict(sol.metrics), "mean_spatial_error_mm": check.mean_spatial_error_mm,
               "step_mean_error_mm": check.step_mean_error_mm, "stable_throughout": check.stable_throughout,
               "min_hessian_eig": float(min(f.min_hessian_eig for f in check.frames))}
    out = sol.replace(schedule=tuple(result.schedule), metrics=metrics,
                      design={**(sol.design or {}), "characterization": report}, retraction_schedule=None)
    out.save(args.out)
    names = len(result.sigma_design)
    tighter = result.sigma_design / result.sigma_characterized
    print(f"{len(result.probes)} probes, {len(result.schedule)} rows ({len(sol.schedule)} in the design): the "
          f"identification's 1-sigma tightens by x{np.median(tighter):.2f} (median over {names} parameters; "
          f"x{tighter.min():.2f} .. x{tighter.max():.2f}), log det(information) +{result.log_det_gain:.1f}")
    for p in result.probes:
        print(f"  at {p['depth_mm']:.0f} mm: field change {p['field_change_mT']} mT ({p['rows']} rows)")
    print(f"wrote {args.out}")
    return 0
