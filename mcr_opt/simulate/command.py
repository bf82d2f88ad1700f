"""``mcr-opt simulate SOLUTION.json -o SIM.json [--segments-per-link S] [rig errors]`` (docs/file-formats.md).

The rig-error flags replay the schedule on a rig that is not the model, as one
:class:`~mcr_opt.rig_conditions.RigCondition` (the same one the robustness report and the
rig-sim plant use): the coils make ``gain * R_mis @ B + offset`` for each commanded field
B (``--field-scale``, ``--misalignment-deg``, ``--field-offset-mT``), the moduli are
scaled (``--stiffness-scale``), a row advances before it sets its field
(``--advance-first``), and emerging segments start at seeded random angles
(``--imperfection-deg``, ``--imperfection-seed``), and the insertion point is not where
the model puts it (``--base-offset-mm``, ``--base-rotation-deg``: the robot's base frame
moved and turned, in the nominal base frame; points and errors stay in the world frame
of the path). Frames keep the commanded field.

``--environment FILE.toml`` replays in the gravity and buoyancy of that file's
``[environment]`` table (a problem file will do; its other tables are not read) instead
of the solution's own ``environment`` (docs/replay.md, "Gravity"); ``--environment none``
replays without gravity.

This module imports numpy and the package's own light modules only (never CasADi or
scipy.optimize), so that the whole command takes a fraction of a second.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from ..fileio import atomic_write_json, refuse_overwrite

MT = 1e-3
# The replay's Newton steps cost O(n) each with the compiled kernel, but O(n^3) on its
# dense path (no C compiler, docs/replay.md): at 1000 segments (3000 unknowns) one 50-row
# dense replay takes hours, so more is refused, not started.
MAX_SEGMENTS = 1000


def add_arguments(p):
    p.add_argument("solution", metavar="SOLUTION.json", help="a solution written by mcr-opt solve")
    p.add_argument("-o", "--out", metavar="SIM.json", required=True, help="simulation output")
    p.add_argument("--segments-per-link", type=int, default=10, metavar="S",
                   help="segments (chain) or rod elements (cosserat) each link is split into "
                        "(default 10: 1 mm on 10 mm links)")
    from .models import DEFAULT_MODEL, REPLAY_MODELS

    p.add_argument("--model", choices=sorted(REPLAY_MODELS), default=DEFAULT_MODEL,
                   help="the replay model: the rigid-link chain (default) or a Cosserat rod (PyElastica, "
                        "docs/cosserat.md)")
    p.add_argument("--friction", type=float, default=0.0, metavar="MU",
                   help="Coulomb friction coefficient against the lumen's wall (cosserat model; default 0)")
    p.add_argument("--wall", choices=("soft", "rigid", "none"), default=None,
                   help="the lumen wall's law (default: the solution's; none: clearance measured, no wall force)")
    p.add_argument("--lumen", metavar="PROBLEM.toml", default=None,
                   help="replay in this problem's [lumen] instead of the solution's (same path points)")
    p.add_argument("--figure", metavar="PNG", default=None,
                   help="draw the replay at every link insertion in its lumen, wall contacts marked")
    p.add_argument("--perturb-deg", type=float, default=0.0, metavar="D",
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
    g.add_argument("--field-scale", type=float, default=1.0, metavar="G",
                   help="the coils make G x every commanded field (a calibration error; default 1)")
    g.add_argument("--field-offset-mT", type=float, nargs=3, default=(0.0, 0.0, 0.0),
                   metavar=("BX", "BY", "BZ"), help="a constant field added to every row [mT] (stray field, "
                                                    "coil offset; present from the start)")
    g.add_argument("--misalignment-deg", type=float, nargs=2, default=(0.0, 0.0), metavar=("AX", "AY"),
                   help="the coil frame rotated about world x, then y [deg] (default 0 0)")
    g.add_argument("--stiffness-scale", type=float, default=1.0, metavar="S",
                   help="the robot's moduli are S x the design's (default 1)")
    g.add_argument("--advance-first", action="store_true",
                   help="within a row, advance and then set the field (the rig's order is the reverse)")
    g.add_argument("--imperfection-deg", type=float, default=0.0, metavar="D",
                   help="std of seeded random starting angles of emerging segments, all axes [deg] (default 0)")
    g.add_argument("--imperfection-seed", type=int, default=0, metavar="N",
                   help="seed of those random angles (default 0)")
    g.add_argument("--base-offset-mm", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "Z"),
                   help="the insertion point off by this much along the nominal base axes [mm] (default 0 0 0)")
    g.add_argument("--base-rotation-deg", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("AX", "AY", "AZ"),
                   help="the insertion direction turned about the nominal base x, then y, then z [deg] "
                        "(default 0 0 0)")


def _finite_within(value, lo, hi) -> bool:
    return math.isfinite(value) and lo <= value <= hi


def rig_condition(args):
    """The :class:`RigCondition` the flags describe (checked: InputError names the flag)."""
    from ..rig_conditions import RigCondition

    if not (math.isfinite(args.field_scale) and 0 < args.field_scale <= 10):
        raise InputError("--field-scale", None, f"must be in (0, 10], got {args.field_scale}")
    offset = np.array(args.field_offset_mT, dtype=float) * MT
    if not np.all(np.isfinite(offset)) or np.any(np.abs(offset) > 0.1):
        raise InputError("--field-offset-mT", None, "must be three finite values within +-100 mT")
    if not all(_finite_within(a, -20.0, 20.0) for a in args.misalignment_deg):
        raise InputError("--misalignment-deg", None, "must be two finite angles within +-20 deg, "
                         f"got {list(args.misalignment_deg)}")
    if not (math.isfinite(args.stiffness_scale) and 0 < args.stiffness_scale <= 10):
        raise InputError("--stiffness-scale", None, f"must be in (0, 10], got {args.stiffness_scale}")
    if not _finite_within(args.imperfection_deg, 0.0, 5.0):
        raise InputError("--imperfection-deg", None, f"must be 0..5, got {args.imperfection_deg}")
    if not 0 <= args.imperfection_seed < 2**63:
        raise InputError("--imperfection-seed", None, f"must be a non-negative integer, got {args.imperfection_seed}")
    base_offset = getattr(args, "base_offset_mm", (0.0, 0.0, 0.0))
    base_rotation = getattr(args, "base_rotation_deg", (0.0, 0.0, 0.0))
    if not all(_finite_within(a, -10.0, 10.0) for a in base_offset):
        raise InputError("--base-offset-mm", None, f"must be three finite values within +-10 mm, got {list(base_offset)}")
    if not all(_finite_within(a, -20.0, 20.0) for a in base_rotation):
        raise InputError("--base-rotation-deg", None, "must be three finite angles within +-20 deg, "
                         f"got {list(base_rotation)}")
    parts = []
    if args.field_scale != 1.0:
        parts.append(f"gain {args.field_scale:g}")
    if np.any(offset):
        parts.append(f"offset {np.round(offset / MT, 6).tolist()} mT")
    if any(args.misalignment_deg):
        parts.append(f"misalignment {list(args.misalignment_deg)} deg")
    if args.stiffness_scale != 1.0:
        parts.append(f"stiffness x{args.stiffness_scale:g}")
    if args.advance_first:
        parts.append("advance first")
    if args.imperfection_deg:
        parts.append(f"imperfection {args.imperfection_deg:g} deg (seed {args.imperfection_seed})")
    if any(base_offset):
        parts.append(f"insertion point {list(base_offset)} mm")
    if any(base_rotation):
        parts.append(f"insertion direction {list(base_rotation)} deg")
    return RigCondition(label=", ".join(parts) or "nominal",
                        field_offset_T=tuple(float(b) for b in offset), gain=float(args.field_scale),
                        misalignment_rad=tuple(math.radians(a) for a in args.misalignment_deg),
                        stiffness_scale=float(args.stiffness_scale), advance_first=bool(args.advance_first),
                        imperfection_rad=math.radians(args.imperfection_deg),
                        imperfection_seed=int(args.imperfection_seed),
                        base_offset_m=tuple(float(a) * 1e-3 for a in base_offset),
                        base_rotation_rad=tuple(math.radians(a) for a in base_rotation))


def check_replayable(path, sol, segments_per_link: int, condition) -> None:
    """Refuse what would make the replay absurd or endless, naming the key (exit 2).

    ``load_solution`` has checked types, shapes, finiteness and that every insertion is
    within the robot's length; here: fields a coil cannot make (beyond the replay's
    ``MAX_FIELD_T`` per axis, in the file or after the rig condition) and chains too long
    to replay.
    """
    from .replay import MAX_FIELD_T

    tables = [("schedule", sol.schedule)]
    if sol.retraction_schedule is not None:
        tables.append(("retraction.schedule", sol.retraction_schedule))
    for key, rows in tables:
        B = np.array([b for _, b in rows], dtype=float)
        over = np.flatnonzero(np.max(np.abs(B), axis=1) > MAX_FIELD_T)
        if over.size:
            i = int(over[0])
            raise InputError(path, f"{key}[{i}].field_T", f"is {B[i].tolist()} T; fields are limited to "
                             f"{MAX_FIELD_T:g} T per axis (a coil makes tens of mT: a unit slip?)")
        applied = B @ condition.field_matrix.T + np.asarray(condition.field_offset_T)
        over = np.flatnonzero(np.max(np.abs(applied), axis=1) > MAX_FIELD_T)
        if over.size:
            raise InputError("--field-scale/--field-offset-mT", None,
                             f"make {key}[{int(over[0])}] of {path} {applied[over[0]].tolist()} T; "
                             f"fields are limited to {MAX_FIELD_T:g} T per axis")
    n_seg = sol.n_links * segments_per_link
    if n_seg > MAX_SEGMENTS:
        raise InputError(path, "robot.n_links", f"{sol.n_links} links x {segments_per_link} segments "
                         f"(--segments-per-link) = {n_seg} segments; the replay takes at most {MAX_SEGMENTS}")


def environment_file(path):
    """The :class:`~mcr_opt.environment.Environment` of a TOML file's required
    ``[environment]`` table (InputError names the file and key); ``"none"``: no gravity."""
    from ..environment import NONE, environment_from_section
    from ..fileio import Section, read_toml

    if str(path) == "none":
        return NONE
    return environment_from_section(Section(path, read_toml(path)).sub("environment", required=True))


def run(args) -> int:
    from ..solution import load_solution

    refuse_overwrite(args.out, args.solution, option="-o")
    check_options(args)
    sol = load_solution(args.solution)
    if args.retract:
        replay_model(sol, args)  # refuses a model that cannot retract
        return _run_retraction(args, *prepare(sol, args))
    doc, result, contact, design, path_points = simulate_document(sol, args)
    atomic_write_json(args.out, doc)
    if args.figure:
        from .figure import replay_figure

        replay_figure(result, path_points, contact, design.link_length_m, design.n_links, args.figure,
                      f"{sol.name}: replay{'' if contact is None else ' in its lumen'}")
    print_summary(doc, sol, args)
    print(f"wrote {args.out}")
    return 0


def simulate_solution(solution, **options):
    """:func:`mcr_opt.simulate`: the replay of a :class:`~mcr_opt.solution.Solution` with the
    command's flags as keywords (their defaults and checks); a
    :class:`~mcr_opt.simulation.Simulation`."""
    import argparse
    import json

    from ..fileio import json_text
    from ..simulation import Simulation
    from ..solution import Solution

    if not isinstance(solution, Solution):
        raise InputError("simulate", "solution", f"must be a Solution (mcr_opt.load_solution), "
                         f"got {type(solution).__name__}")
    parser = argparse.ArgumentParser(add_help=False)
    add_arguments(parser)  # the flags' own defaults: one definition for the command and the library
    args = parser.parse_args([solution.file or "solution.json", "-o", "-"])
    reserved = {"solution", "out", "figure", "retract"}
    for key, value in options.items():
        if key in reserved or not hasattr(args, key):
            known = sorted(k for k in vars(args) if k not in reserved)
            raise InputError("simulate", key, f"unknown option; one of {', '.join(known)}")
        setattr(args, key, value)
    doc = simulate_document(solution, args)[0]
    return Simulation.from_document(json.loads(json_text(doc, "simulation")), "")


def check_options(args) -> None:
    """The numeric options that are not a rig condition (InputError names the flag)."""
    if not 1 <= args.segments_per_link <= 200:
        raise InputError("--segments-per-link", None, f"must be 1..200, got {args.segments_per_link}")
    if not _finite_within(args.perturb_deg, 0.0, 10.0):
        raise InputError("--perturb-deg", None, f"must be 0..10, got {args.perturb_deg}")
    if not _finite_within(args.friction, 0.0, 2.0):
        raise InputError("--friction", None, f"must be 0..2, got {args.friction}")
    from .models import model_for

    model_for(args.model)  # the name


def replay_model(sol, args):
    """The :class:`~mcr_opt.simulate.models.ReplayModel` ``--model`` names, set up for
    ``sol`` and checked against it and the flags (InputError names the flag or key)."""
    from .models import model_for

    model = model_for(args.model, sol, args.friction, math.radians(args.perturb_deg))
    model.check(sol, sol.file or "solution", args.friction, args.retract)
    return model


def prepare(sol, args):
    """(solution in the replay's environment, placed design, remaining condition, condition, contact)."""
    condition = rig_condition(args)
    environment = getattr(args, "environment", None)
    if environment is not None:
        sol = sol.with_environment(environment_file(environment))
        if sol.environment.active and sol.diameter_m is None:
            raise InputError(sol.file or "solution", "robot.diameter_m", "is required to replay with gravity")
    check_replayable(sol.file or "solution", sol, args.segments_per_link, condition)
    from .replay import design_from_solution

    design = design_from_solution(sol)[0]
    placed, rest = condition.placed(design)
    return sol, placed, rest, condition, _contact(args, sol, design)


def simulate_document(sol, args):
    """Replay a :class:`~mcr_opt.solution.Solution` as the flags in ``args`` say (the
    parser's names; ``mcr_opt.simulate`` passes its keywords through the same):
    (SIM.json document, replay result, contact, design, path points)."""
    from .replay import design_from_solution

    check_options(args)
    sol, placed, rest, condition, contact = prepare(sol, args)
    model = replay_model(sol, args)
    if args.friction and (contact is None or contact.wall_N_per_m2 is None):
        raise InputError("--friction", None, f"needs a wall: {sol.file or 'the solution'} replays without one "
                         "(a lumen, --lumen PROBLEM.toml, and not --wall none)")
    design, schedule, path_points = design_from_solution(sol)
    result, extra = model.replay(placed, schedule, args.segments_per_link, path_points, rest, contact)
    doc = {**result.to_json(), "model": model.name, **extra}
    if not condition.is_nominal:
        doc["rig_condition"] = condition.to_json()  # what the frames were replayed under
    if args.perturb_deg:
        doc["perturbation_deg"] = args.perturb_deg
    if sol.environment.active:
        doc["environment"] = sol.environment.to_json()  # what the frames were replayed in
    return doc, result, contact, design, path_points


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


def _contact(args, sol, design):
    """The lumen to replay in (the solution's, or ``--lumen``'s), with its wall law
    (``--wall`` over the lumen's own); None without a lumen."""
    from dataclasses import replace

    from .contact import lumen_contact

    lumen = sol.lumen
    if args.lumen:
        from ..problem_reader import load_problem

        problem = load_problem(args.lumen, check_solver_options=False)
        if problem.lumen is None:
            raise InputError(args.lumen, "lumen", "is required for --lumen")
        if len(problem.lumen.radius_m) != sol.n_links + 1:
            raise InputError(args.lumen, "lumen.radius_mm", f"has {len(problem.lumen.radius_m)} points; "
                             f"the solution's path has {sol.n_links + 1}")
        lumen = problem.lumen
    if lumen is None:
        if args.wall is not None:
            raise InputError("--wall", None, f"{args.solution} has no lumen (use --lumen PROBLEM.toml)")
        return None
    if sol.diameter_m is None or sol.path_points_m is None:
        raise InputError(args.solution, "robot.diameter_m", "is required to replay in a lumen")
    lumen.check(args.lumen or args.solution, "lumen.", robot_radius_m=sol.diameter_m / 2)  # the one check
    wall = args.wall or lumen.wall
    if wall != "none":
        lumen = replace(lumen, wall=wall)
    return lumen_contact(lumen, sol.path_points_m, sol.diameter_m, design.bending_EI_Nm2,
                         wall=wall != "none")
