"""The library's replay of a solution (:func:`mcr_opt.simulate`, docs/python-api.md): the
options of ``mcr-opt simulate`` as one checked record, :class:`ReplayOptions`, and the
replay they describe. ``mcr-opt simulate`` (:mod:`mcr_opt.replay.command`) parses its
flags into the same record; this module never imports the command.

The rig-error options replay the schedule on a rig that is not the model, as one
:class:`~mcr_opt.rig_conditions.RigCondition` (the same one the robustness report and the
rig-sim plant use): the coils make ``gain * R_mis @ B + offset`` for each commanded field
B (``field_scale``, ``misalignment_deg``, ``field_offset_mT``), the moduli are scaled
(``stiffness_scale``), a row advances before it sets its field (``advance_first``),
emerging segments start at seeded random angles (``imperfection_deg``,
``imperfection_seed``), and the insertion point is not where the model puts it
(``base_offset_mm``, ``base_rotation_deg``: the robot's base frame moved and turned, in
the nominal base frame; points and errors stay in the world frame of the path). Frames
keep the commanded field. ``environment`` (a TOML file with an ``[environment]`` table,
or ``"none"``) replays in that gravity and buoyancy instead of the solution's own.

It imports numpy and the package's own light modules only (never CasADi or
scipy.optimize), so that the whole command takes a fraction of a second.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .models import DEFAULT_MODEL

MT = 1e-3
# The replay's Newton steps cost O(n) each with the compiled kernel, but O(n^3) on its
# dense path (no C compiler, docs/replay.md): at 1000 segments (3000 unknowns) one 50-row
# dense replay takes hours, so more is refused, not started.
MAX_SEGMENTS = 1000


@dataclass(frozen=True)
class ReplayOptions:
    """What to replay and how: the flags of ``mcr-opt simulate`` (their names with
    underscores, their defaults). Values are checked where they are used
    (:func:`check_options`, :func:`rig_condition`), InputError naming the flag."""

    segments_per_link: int = 10
    model: str = DEFAULT_MODEL
    friction: float = 0.0
    wall: str | None = None  # soft | rigid | none; None: the solution's own
    lumen: str | None = None  # a PROBLEM.toml whose [lumen] replaces the solution's
    perturb_deg: float = 0.0
    retract: str | None = None  # None, or auto | designed | reversed (the command's --retract)
    environment: str | None = None  # a TOML file with [environment], or "none"
    field_scale: float = 1.0
    field_offset_mT: tuple = (0.0, 0.0, 0.0)
    misalignment_deg: tuple = (0.0, 0.0)
    stiffness_scale: float = 1.0
    advance_first: bool = False
    imperfection_deg: float = 0.0
    imperfection_seed: int = 0
    base_offset_mm: tuple = (0.0, 0.0, 0.0)
    base_rotation_deg: tuple = (0.0, 0.0, 0.0)
    magnetization_deg: float = 0.0
    magnetization_scale: float = 0.0
    magnetization_seed: int = 0

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls)]

    @classmethod
    def from_namespace(cls, args) -> "ReplayOptions":
        """The options of a parsed command line (an argparse namespace with these names)."""
        return cls(**{name: getattr(args, name) for name in cls.names() if hasattr(args, name)})


def simulate_solution(solution, **options):
    """:func:`mcr_opt.simulate`: the replay of a :class:`~mcr_opt.solution.Solution` with
    the command's flags as keywords (``segments_per_link=10``, ``stiffness_scale=0.9``,
    ...: :class:`ReplayOptions`); a :class:`~mcr_opt.simulation.Simulation`."""
    from ..fileio import json_text
    from ..simulation import Simulation
    from ..solution import Solution

    if not isinstance(solution, Solution):
        raise InputError("simulate", "solution", f"must be a Solution (mcr_opt.load_solution), "
                         f"got {type(solution).__name__}")
    allowed = [name for name in ReplayOptions.names() if name != "retract"]
    for key in options:
        if key not in allowed:
            raise InputError("simulate", key, f"unknown option; one of {', '.join(sorted(allowed))}")
    doc = simulate_document(solution, ReplayOptions(**options))[0]
    return Simulation.from_document(json.loads(json_text(doc, "simulation")), "")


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
    from ..rig_conditions import MagnetizationScale, MagnetizationTurn

    turn = getattr(args, "magnetization_deg", 0.0)
    scale = getattr(args, "magnetization_scale", 0.0)
    seed = getattr(args, "magnetization_seed", 0)
    if not _finite_within(turn, 0.0, MagnetizationTurn.max_size):
        raise InputError("--magnetization-deg", None, f"must be 0..{MagnetizationTurn.max_size:g}, got {turn}")
    if not _finite_within(scale, 0.0, MagnetizationScale.max_size):
        raise InputError("--magnetization-scale", None, f"must be 0..{MagnetizationScale.max_size:g}, got {scale}")
    if not 0 <= seed < 2**63:
        raise InputError("--magnetization-seed", None, f"must be a non-negative integer, got {seed}")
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
    if turn or scale:
        parts.append(f"as built: magnetization turned {turn:g} deg, moments +-{100 * scale:g} % (robot {seed})")
    return RigCondition(label=", ".join(parts) or "nominal",
                        field_offset_T=tuple(float(b) for b in offset), gain=float(args.field_scale),
                        misalignment_rad=tuple(math.radians(a) for a in args.misalignment_deg),
                        stiffness_scale=float(args.stiffness_scale), advance_first=bool(args.advance_first),
                        imperfection_rad=math.radians(args.imperfection_deg),
                        imperfection_seed=int(args.imperfection_seed),
                        base_offset_m=tuple(float(a) * 1e-3 for a in base_offset),
                        base_rotation_rad=tuple(math.radians(a) for a in base_rotation),
                        magnetization_turn_rad=math.radians(turn), magnetization_scale=float(scale),
                        magnetization_seed=int(seed))


def check_replayable(path, sol, segments_per_link: int, condition) -> None:
    """Refuse what would make the replay absurd or endless, naming the key (exit 2).

    ``load_solution`` has checked types, shapes, finiteness and that every insertion is
    within the robot's length; here: fields a coil cannot make (beyond the replay's
    ``MAX_FIELD_T`` per axis, in the file or after the rig condition) and chains too long
    to replay.
    """
    from .chain import MAX_FIELD_T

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
    """The :class:`~mcr_opt.replay.models.ReplayModel` ``--model`` names, set up for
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
    from .chain import design_from_solution

    design = design_from_solution(sol)[0]
    placed, rest = condition.placed(design)
    return sol, placed, rest, condition, lumen_contact_of(args, sol, design)


def simulate_document(sol, args):
    """Replay a :class:`~mcr_opt.solution.Solution` as the flags in ``args`` say (the
    parser's names; ``mcr_opt.simulate`` passes its keywords through the same):
    (SIM.json document, replay result, contact, design, path points)."""
    from .chain import design_from_solution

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


def lumen_contact_of(args, sol, design):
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
            raise InputError("--wall", None, f"{sol.file or 'the solution'} has no lumen (use --lumen PROBLEM.toml)")
        return None
    if sol.diameter_m is None or sol.path_points_m is None:
        raise InputError(sol.file or "solution", "robot.diameter_m", "is required to replay in a lumen")
    lumen.check(args.lumen or sol.file or "solution", "lumen.", robot_radius_m=sol.diameter_m / 2)  # the one check
    wall = args.wall or lumen.wall
    if wall != "none":
        lumen = replace(lumen, wall=wall)
    return lumen_contact(lumen, sol.path_points_m, sol.diameter_m, design.bending_EI_Nm2,
                         wall=wall != "none")
