"""``mcr-opt robustness SOLUTION.json -o OUT``: how a design fares on a rig that is not the model.

Replays the solution's schedule under each declared scenario (one rig error at a time,
full size, both signs) and under seeded Monte-Carlo draws (every error at once, uniform
within its size, plus the robot's random imperfections), and writes
``OUT/robustness.json``, ``OUT/robustness.txt`` and ``OUT/robustness.png``.

Which errors: ``--robust-from PROBLEM.toml`` (its ``[robust]`` table) when given, else the
solution's own ``design.robust``, else :data:`mcr_opt.rig_conditions.DEFAULT_ROBUST`. The
explicit flag wins over the file so that a design can be judged against another spec
than the one it was designed for (a robust design against the baseline's spec).

OUT is a folder of this command's own (checked before the replays: it may hold only the
three files above) and is replaced as a unit (:class:`mcr_opt.fileio.OutputFolder`):
an interrupt or a failure leaves the previous outputs, never a mixture of two runs, and
a run with ``--no-figures`` leaves no older figure beside its numbers.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from ..errors import InputError

FORMAT = "mcr-opt/robustness"
VERSION = 1
MAX_DRAWS = 100000
OUTPUTS = ("robustness.json", "robustness.txt", "robustness.png")


def add_arguments(p):
    p.add_argument("solution", metavar="SOLUTION.json", help="a solution written by mcr-opt solve")
    p.add_argument("-o", "--out", metavar="OUT", required=True, help="output folder")
    p.add_argument("--draws", type=int, default=None, metavar="N",
                   help="Monte-Carlo draws (default: the spec's monte_carlo, 200); 0 = scenarios only")
    p.add_argument("--seed", type=int, default=None, metavar="S", help="seed of the draws (default: the spec's, 0)")
    p.add_argument("--robust-from", metavar="PROBLEM.toml", default=None,
                   help="take the error classes from this file's [robust] table")
    p.add_argument("--imperfection-deg", type=float, default=None, metavar="D",
                   help="std of the random starting angles of emerging segments in every draw, all axes "
                        "[deg] (default 0.006, about 1e-4 rad; 0 for a perfect robot)")
    p.add_argument("--magnetization-deg", type=float, default=None, metavar="D",
                   help="also judge the robot as built: each link's magnetization turned by D deg (seeded "
                        "robots; the [robust] class magnetization_deg)")
    p.add_argument("--magnetization-scale", type=float, default=None, metavar="S",
                   help="also judge each link's moment scaled within 1 +- S (the class magnetization_scale)")
    p.add_argument("--segments-per-link", type=int, default=10, metavar="S",
                   help="replay resolution (default 10: 1 mm segments on 10 mm links)")
    p.add_argument("--workers", type=int, default=None, metavar="W", help="processes (default: one per core)")
    from ..replay.models import DEFAULT_MODEL, REPLAY_MODELS

    p.add_argument("--model", choices=sorted(REPLAY_MODELS), default=DEFAULT_MODEL,
                   help="the replay model of every condition (as simulate --model; docs/cosserat.md)")
    p.add_argument("--no-figures", action="store_true", help="skip robustness.png")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _check_args(args):
    """Check the flags and the output folder; returns the :class:`OutputFolder`."""
    if args.draws is not None and not 0 <= args.draws <= MAX_DRAWS:
        raise InputError("--draws", None, f"must be 0..{MAX_DRAWS}, got {args.draws}")
    if args.seed is not None and args.seed < 0:
        raise InputError("--seed", None, f"must be >= 0, got {args.seed}")
    from ..rig_conditions import Imperfection

    if args.imperfection_deg is not None and not (np.isfinite(args.imperfection_deg)
                                                  and 0 <= args.imperfection_deg <= Imperfection.max_size):
        raise InputError("--imperfection-deg", None,
                         f"must be 0..{Imperfection.max_size:g}, got {args.imperfection_deg}")
    if not 1 <= args.segments_per_link <= 200:
        raise InputError("--segments-per-link", None, f"must be 1..200, got {args.segments_per_link}")
    if args.workers is not None and args.workers < 1:
        raise InputError("--workers", None, f"must be >= 1, got {args.workers}")
    from ..fileio import OutputFolder, refuse_overwrite

    refuse_overwrite(args.out, args.solution, args.robust_from, option="-o")
    return OutputFolder(args.out, owned=OUTPUTS)  # checked now, before the replays


def spec_from_problem_file(path):
    """The ``[robust]`` table of a problem file (only that table is read and checked)."""
    from ..fileio import Section, read_toml
    from ..rig_conditions import robust_spec_from_section

    doc = read_toml(path)
    table = doc.get("robust")
    if table is None:
        raise InputError(path, "robust", "no [robust] table in this file")
    return robust_spec_from_section(Section(path, table, "robust."), present=True)


def spec_from_solution(sol):
    """``(spec, listed scenarios)`` of a solution's ``design.robust``; ``(None, None)``
    when the solution has none (a design made without a robust spec)."""
    from ..rig_conditions import robust_spec_from_json

    if sol.design is None:
        return None, None
    return robust_spec_from_json(sol.design.get("robust"), sol.file, "design.robust")


def choose_spec(args, sol):
    """(spec, declared scenarios or None, source) by the precedence in the module doc, with
    the fabrication classes of ``--magnetization-deg`` / ``--magnetization-scale`` added."""
    spec, scenarios, source = _base_spec(args, sol)
    extra = {key: value for key, value in (("magnetization_deg", getattr(args, "magnetization_deg", None)),
                                           ("magnetization_scale", getattr(args, "magnetization_scale", None)))
             if value is not None}
    if not extra:
        return spec, scenarios, source
    from dataclasses import replace

    from ..rig_conditions import robust_spec_from_sizes

    for key, value in extra.items():
        if not (np.isfinite(value) and value > 0):
            raise InputError(f"--{key.replace('_', '-')}", None, f"must be > 0, got {value}")
    try:
        added = robust_spec_from_sizes(extra, "command line", "robust").classes
    except InputError as exc:
        raise InputError(f"--{exc.key.rsplit('.', 1)[-1].replace('_', '-')}", None, exc.message) from None
    kept = tuple(c for c in spec.classes if c.key not in extra)
    listed = None if scenarios is None else scenarios + [c for cls in added for c in cls.scenarios()]
    return replace(spec, classes=kept + added), listed, f"{source} + " + ", ".join(
        f"{k} = {v:g}" for k, v in extra.items())


def _base_spec(args, sol):
    from ..rig_conditions import default_robust_spec

    if args.robust_from:
        return spec_from_problem_file(args.robust_from), None, str(args.robust_from)
    spec, scenarios = spec_from_solution(sol)
    if spec is not None:
        return spec, scenarios, f"{args.solution} (design.robust)"
    return default_robust_spec(), None, "default (mcr_opt.rig_conditions.DEFAULT_ROBUST)"


def run(args) -> int:
    from ..fileio import atomic_write_bytes, atomic_write_json, atomic_write_text
    from ..replay.chain import design_from_solution
    from ..solution import load_solution
    from .evaluate import DEFAULT_IMPERFECTION_DEG, evaluate
    from .report import describe_classes, table

    from ..replay.models import model_for

    folder = _check_args(args)
    sol = load_solution(args.solution)
    model_name = getattr(args, "model", "chain")
    model = model_for(model_name, sol)
    model.check(sol, args.solution, 0.0, None)
    design, schedule, path = design_from_solution(sol)
    if path is None:
        raise InputError(args.solution, "path.link_points_m", "is required: the report measures the error to the path")
    spec, declared, source = choose_spec(args, sol)
    imperfection = DEFAULT_IMPERFECTION_DEG if args.imperfection_deg is None else float(args.imperfection_deg)
    t0 = time.perf_counter()
    contact = None
    if sol.lumen is not None:  # the clearance beside the error, in the solution's lumen (with its wall)
        from ..replay.contact import lumen_contact

        contact = lumen_contact(sol.lumen, path, sol.diameter_m, design.bending_EI_Nm2)
    rb = evaluate(design, schedule, path, spec, draws=args.draws, seed=args.seed, imperfection_deg=imperfection,
                  declared=declared, spec_source=source, segments_per_link=args.segments_per_link,
                  workers=args.workers, progress=not args.no_progress and sys.stderr.isatty(), contact=contact,
                  model=model)
    seconds = time.perf_counter() - t0
    name = sol.name or Path(args.solution).stem
    text = table(rb, f"robustness of {name} ({args.solution}), {model_name} replay at {args.segments_per_link} "
                     "segments/link")
    doc = {"format": FORMAT, "version": VERSION, "solution": str(args.solution), "problem": sol.name,
           "model": model_name, **rb.to_json(), "seconds": seconds}
    png = None
    if not args.no_figures:
        from .figure import figure_png

        png = figure_png(rb, f"{name}: robustness to rig errors ({describe_classes(rb.spec)})")
    with folder.staging() as tmp:  # the folder is replaced as a unit: no mixture of two runs
        atomic_write_json(tmp / "robustness.json", doc)
        atomic_write_text(tmp / "robustness.txt", text)
        if png is not None:
            atomic_write_bytes(tmp / "robustness.png", png)
    print(text, end="")
    print(f"{len(rb.scenarios) + len(rb.draws)} replays in {seconds:.1f} s; wrote {args.out}")
    return 0

