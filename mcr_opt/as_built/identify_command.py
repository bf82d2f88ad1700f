"""``mcr-opt identify RUN.jsonl [RUN.jsonl ...] --solution SOLUTION.json -o ASBUILT.toml``
(docs/as_built.md): the robot as built, fitted to every measured frame of the runs."""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError


def add_arguments(p) -> None:
    p.add_argument("logs", nargs="+", metavar="RUN.jsonl", help="run logs of this solution's robot (run --observe, "
                                                                 "--closed-loop, or a characterization)")
    p.add_argument("--solution", required=True, metavar="SOLUTION.json", help="the design the robot was built to")
    p.add_argument("-o", "--out", required=True, metavar="ASBUILT.toml", help="the robot as built")
    p.add_argument("--noise-mm", type=float, default=0.2, metavar="MM",
                   help="the tracker's noise per coordinate (default 0.2 mm)")
    p.add_argument("--tolerance-deg", type=float, default=5.0, metavar="DEG",
                   help="prior width of each link's magnetization direction (default 5 deg: the fabrication tolerance)")
    p.add_argument("--tolerance-scale", type=float, default=0.10, metavar="S",
                   help="prior width of each link's moment, relative (default 0.10)")
    p.add_argument("--stray-prior-mT", type=float, default=1.0, metavar="MT",
                   help="prior width of the stray field per axis (default 1 mT)")


def _positive(name: str, value: float, high: float) -> float:
    if not (math.isfinite(value) and 0 < value <= high):
        raise InputError(f"--{name}", None, f"must be in (0, {high:g}], got {value}")
    return float(value)


def run(args) -> int:
    from ..fileio import refuse_overwrite
    from ..replay.chain import design_from_solution
    from ..solution import load_solution
    from .identify import Priors, identify
    from .observations import read_runs
    from .document import as_built_of

    noise = _positive("noise-mm", args.noise_mm, 10.0)
    priors = Priors(_positive("tolerance-deg", args.tolerance_deg, 45.0),
                    _positive("tolerance-scale", args.tolerance_scale, 1.0),
                    _positive("stray-prior-mT", args.stray_prior_mT, 50.0))
    refuse_overwrite(args.out, args.solution, *args.logs, option="-o")
    sol = load_solution(args.solution)
    runs = [run for log in args.logs for run in read_runs(log, sol.fingerprint)]
    runs = [run for run in runs if run.observations]  # (a first attempt that faulted at once has none)
    if not runs:
        raise InputError(args.logs[0], "measured_points_mm", "no row holds a usable frame: nothing was measured "
                         "(record the run with mcr-opt run --observe and a tracker)")
    design = design_from_solution(sol)[0]
    if np.any(np.linalg.norm(design.moments_body_Am2, axis=1) <= 0):
        raise InputError(args.solution, "robot.magnetization_Am2", "every link needs a designed moment: a direction "
                         "is identified around it")
    if np.any(design.weight_N_per_m):
        raise InputError(args.solution, "environment", "identification models no gravity yet: replay the "
                         "observed runs without it (environment gravity [0, 0, 0])")
    result = identify(design, runs, noise_mm=noise, priors=priors)
    held = result.held_by_prior()
    if len(held) == result.model.n_params:
        raise InputError(args.logs[0], None, "the frames constrain no parameter beyond its prior (the field barely "
                         "bent the robot): observe a characterization run (mcr-opt characterize)")
    record = as_built_of(result, sol, runs, args, priors)
    record.save(args.out)
    for run in runs:
        if run.outcome != "completed":
            print(f"note: a run in {run.file} ended {run.outcome or 'early'} after {len(run.commands)} rows; "
                  "its frames are used")
    print(summary(record, result))
    print(f"wrote {args.out}")
    return 0


def summary(record, result) -> str:
    design = result.model.u
    built = record.magnetization_Am2 / np.linalg.norm(record.magnetization_Am2, axis=1, keepdims=True)
    turned = np.degrees(np.arccos(np.clip(np.sum(design * built, axis=1), -1.0, 1.0)))
    lines = [f"identified from {result.n_points} points ({result.n_outliers} beyond "
             f"{3:g} sigma) in {result.seconds:.1f} s: fit rms {record.fit_rms_mm:.3f} mm "
             f"(reduced chi2 {result.chi2_reduced:.2f})"]
    for i in range(record.n_links):
        lines.append(f"  link {i}: magnetization turned {turned[i]:.2f} deg from the design "
                     f"(1-sigma {record.magnetization_sigma_deg[i]:.2f} deg), moment x{record.moment_scale[i]:.3f} "
                     f"(+- {record.moment_scale_sigma[i]:.3f})")
    lines.append(f"  stray field {np.round(record.stray_field_mT, 3).tolist()} mT "
                 f"(+- {np.round(record.stray_field_sigma_mT, 3).tolist()})")
    lines.append(f"  gauge: stiffness_scale fixed at 1 (moment/stiffness ratios only)")
    held = result.held_by_prior()
    if held:
        lines.append(f"  held by the prior (the data barely constrain them): {', '.join(held)}")
    return "\n".join(lines)
