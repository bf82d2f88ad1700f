"""``mcr-opt simulate SOLUTION.json -o SIM.json [--segments-per-link S] [rig errors]`` (docs/file-formats.md).

Parses the flags into a :class:`~mcr_opt.replay.request.ReplayOptions` and runs the
library's replay (:mod:`mcr_opt.replay.request`, which says what each rig-error flag
does), then writes SIM.json, the figure and a summary. ``--environment FILE.toml``
replays in the gravity and buoyancy of that file's ``[environment]`` table (a problem
file will do; its other tables are not read) instead of the solution's own environment
(docs/replay.md, "Gravity"); ``--environment none`` replays without gravity.

Like the library module, it imports numpy and the package's own light modules only.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from ..fileio import atomic_write_json, refuse_overwrite
from .request import ReplayOptions, check_options, prepare, replay_model, simulate_document

DEFAULTS = ReplayOptions()


def add_arguments(p):
    p.add_argument("solution", metavar="SOLUTION.json", help="a solution written by mcr-opt solve")
    p.add_argument("-o", "--out", metavar="SIM.json", required=True, help="simulation output")
    p.add_argument("--segments-per-link", type=int, default=DEFAULTS.segments_per_link, metavar="S",
                   help="segments (chain) or rod elements (cosserat) each link is split into "
                        "(default 10: 1 mm on 10 mm links)")
    from .models import REPLAY_MODELS

    p.add_argument("--model", choices=sorted(REPLAY_MODELS), default=DEFAULTS.model,
                   help="the replay model: the rigid-link chain (default) or a Cosserat rod (PyElastica, "
                        "docs/cosserat.md)")
    p.add_argument("--friction", type=float, default=DEFAULTS.friction, metavar="MU",
                   help="Coulomb friction coefficient against the lumen's wall (cosserat model; default 0)")
    p.add_argument("--wall", choices=("soft", "rigid", "none"), default=None,
                   help="the lumen wall's law (default: the solution's; none: clearance measured, no wall force)")
    p.add_argument("--lumen", metavar="PROBLEM.toml", default=None,
                   help="replay in this problem's [lumen] instead of the solution's (same path points)")
    p.add_argument("--figure", metavar="PNG", default=None,
                   help="draw the replay at every link insertion in its lumen, wall contacts marked")
    p.add_argument("--perturb-deg", type=float, default=DEFAULTS.perturb_deg, metavar="D",
                   help="small deterministic asymmetric starting angle of every emerging segment [deg] "
                        "(default 0)")
    p.add_argument("--retract", nargs="?", const="auto", choices=("auto", "designed", "reversed"), default=None,
                   metavar="designed|reversed",
                   help="replay the way out after the insertion: the solution's designed retraction "
                        "(designed; `solve --retract`), or the insertion run backwards (reversed); "
                        "without a value, designed when the solution has one, else reversed")
    p.add_argument("--environment", metavar="FILE.toml", default=None,
                   help="replay with the [environment] table (gravity, densities) of this TOML file, e.g. a "
                        "problem file, instead of the solution's own environment ('none': without gravity)")
    g = p.add_argument_group("rig errors (what-if replays on a rig that is not the model)")
    g.add_argument("--field-scale", type=float, default=DEFAULTS.field_scale, metavar="G",
                   help="the coils make G x every commanded field (a calibration error; default 1)")
    g.add_argument("--field-offset-mT", type=float, nargs=3, default=DEFAULTS.field_offset_mT,
                   metavar=("BX", "BY", "BZ"), help="a constant field added to every row [mT] (stray field, "
                                                    "coil offset; present from the start)")
    g.add_argument("--misalignment-deg", type=float, nargs=2, default=DEFAULTS.misalignment_deg, metavar=("AX", "AY"),
                   help="the coil frame rotated about world x, then y [deg] (default 0 0)")
    g.add_argument("--stiffness-scale", type=float, default=DEFAULTS.stiffness_scale, metavar="S",
                   help="the robot's moduli are S x the design's (default 1)")
    g.add_argument("--advance-first", action="store_true",
                   help="within a row, advance and then set the field (the rig's order is the reverse)")
    g.add_argument("--imperfection-deg", type=float, default=DEFAULTS.imperfection_deg, metavar="D",
                   help="std of seeded random starting angles of emerging segments, all axes [deg] (default 0)")
    g.add_argument("--imperfection-seed", type=int, default=DEFAULTS.imperfection_seed, metavar="N",
                   help="seed of those random angles (default 0)")
    g.add_argument("--base-offset-mm", type=float, nargs=3, default=DEFAULTS.base_offset_mm, metavar=("X", "Y", "Z"),
                   help="the insertion point off by this much along the nominal base axes [mm] (default 0 0 0)")
    g.add_argument("--base-rotation-deg", type=float, nargs=3, default=DEFAULTS.base_rotation_deg, metavar=("AX", "AY", "AZ"),
                   help="the insertion direction turned about the nominal base x, then y, then z [deg] "
                        "(default 0 0 0)")
    g.add_argument("--magnetization-deg", type=float, default=DEFAULTS.magnetization_deg, metavar="D",
                   help="the robot as built: each link's magnetization turned by D deg about a seeded random "
                        "axis normal to it (default 0)")
    g.add_argument("--magnetization-scale", type=float, default=DEFAULTS.magnetization_scale, metavar="S",
                   help="the robot as built: each link's moment x a seeded factor within 1 +- S (default 0)")
    g.add_argument("--magnetization-seed", type=int, default=DEFAULTS.magnetization_seed, metavar="N",
                   help="which seeded robot (default 0)")


def run(args) -> int:
    from ..solution import load_solution

    refuse_overwrite(args.out, args.solution, option="-o")
    options = ReplayOptions.from_namespace(args)
    check_options(options)
    sol = load_solution(args.solution)
    if options.retract:
        replay_model(sol, options)  # refuses a model that cannot retract
        return _run_retraction(args, *prepare(sol, options))
    doc, result, contact, design, path_points = simulate_document(sol, options)
    atomic_write_json(args.out, doc)
    if args.figure:
        from .figure import replay_figure

        replay_figure(result, path_points, contact, design.link_length_m, design.n_links, args.figure,
                      f"{sol.name}: replay{'' if contact is None else ' in its lumen'}")
    print_summary(doc, sol, args)
    print(f"wrote {args.out}")
    return 0


def print_summary(doc, sol, args) -> None:
    m = doc["metrics"]
    label = doc.get("rig_condition", {}).get("label", "nominal")
    where = "" if label == "nominal" else f" ({label})"
    if sol.environment.active:
        where += f" (gravity {list(sol.environment.gravity_m_per_s2)} m/s^2)"
    if doc.get("model", "chain") != "chain":
        where += f" ({doc['model']}{f', friction {args.friction:g}' if args.friction else ''})"
    print(f"{len(doc['frames'])} frames at {args.segments_per_link} segments/link{where}: mean error "
          f"{m['mean_spatial_error_mm']:.3f} mm, steps {np.round(m['step_mean_error_mm'], 2).tolist()}, "
          f"stable throughout: {m['stable_throughout']}, max twist {m['max_twist_deg']:.2f} deg")
    if m.get("min_clearance_mm") is not None:
        at = m["min_clearance_at"]
        print(f"lumen: smallest clearance {m['min_clearance_mm']:.3f} mm ({at['robot_arc_mm']:.0f} mm along the robot "
              f"at {at['insertion_mm']:.0f} mm inserted), contact free: {m['contact_free']}, "
              f"largest wall force {m['max_contact_force_mN']:.3f} mN")


def _run_retraction(args, sol, placed, rest, condition, contact) -> int:
    """``simulate --retract``: the insertion, then the way out on the same robot (docs/replay.md)."""
    from .retraction import DESIGNED, REVERSED, retract, reversed_schedule

    source = args.retract
    if source == "auto":
        source = DESIGNED if sol.retraction_schedule is not None else REVERSED
    if source == DESIGNED and sol.retraction_schedule is None:
        raise InputError(args.solution, "retraction", "is absent: design one with `mcr-opt solve --retract`, "
                         "or replay the insertion backwards with `--retract reversed`")
    rows = sol.retraction_schedule if source == DESIGNED else reversed_schedule(sol.schedule)
    out = retract(placed, sol.schedule, rows, args.segments_per_link, sol.path_points_m,
                  perturbation_rad=math.radians(args.perturb_deg), condition=rest, source=source,
                  contact=contact)
    doc = out.to_json()
    if not condition.is_nominal:
        doc["rig_condition"] = condition.to_json()
    if args.perturb_deg:
        doc["perturbation_deg"] = args.perturb_deg
    atomic_write_json(args.out, doc)
    m = doc["metrics"]
    where = "" if condition.is_nominal else f" ({condition.label})"
    fmt = lambda v: "n/a" if v is None else f"{v:.3f} mm"
    print(f"retraction ({source}), {len(out.result.frames)} frames at {args.segments_per_link} segments/link{where}: "
          f"follow-the-leader error mean {fmt(m['mean_path_error_mm'])}, max {fmt(m['max_path_error_mm'])}; "
          f"whole-link steps {np.round(m['step_mean_error_mm'], 2).tolist()}; stable throughout: "
          f"{m['stable_throughout']}, max twist {m['max_twist_deg']:.2f} deg")
    print(f"wrote {args.out}")
    return 0


