"""``solution.json`` (docs/file-formats.md): built from a design, and read back with every value checked."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .fileio import check_array, check_number, read_json

FORMAT = "mcr-opt/solution"
VERSION = 1


def build_solution(problem, best, results, solve_time_s: float, steps: list, path_points_world,
                   extra: dict | None = None) -> dict:
    """The solution document for the chosen start ``best`` (a multistart.StartResult);
    ``path_points_world`` (N+1, 3) are the desired path's link points, world frame."""
    robot = problem.robot
    replay = best.replay
    lumen = getattr(problem, "lumen", None)
    if lumen is not None:  # the metrics of the replay in the lumen, as `simulate` replays it
        replay = lumen_replay(problem, best.directions, best.schedule, path_points_world)
    sol = {
        "format": FORMAT, "version": VERSION,
        "problem": problem.name,
        "description": problem.description,
        "formulation": problem.formulation,
        "base_frame": {"origin_m": problem.base_origin_m, "rotation": problem.base_rotation},
        "robot": {
            "n_links": robot.n_links, "link_length_m": robot.link_length_m,
            "diameter_m": robot.diameter_m, "core_diameter_m": robot.core_diameter_m,
            "magnetization_A_per_m": robot.magnetization_A_per_m,
            "moduli_Pa": list(robot.moduli_Pa),
            "joint_stiffness_Nm_per_rad": robot.joint_stiffness_table,
            "magnetization_Am2": robot.link_moment_Am2 * np.asarray(best.directions),
        },
        "path": {"link_points_m": path_points_world},
        "lumen": None if lumen is None else lumen.to_json(),
        "steps": steps,
        "schedule": [{"insertion_m": s, "field_T": B} for s, B in best.schedule],
        "insertion": {"increment_m": problem.increment_m, "rate_hz": problem.rate_hz},
        "metrics": {
            "mean_spatial_error_mm": replay.mean_spatial_error_mm,
            "step_mean_error_mm": replay.step_mean_error_mm,
            "max_twist_deg": replay.max_twist_deg,
            "stable_throughout": replay.stable_throughout,
            "min_hessian_eig": float(min((f.min_hessian_eig for f in replay.frames), default=0.0)),
            "replay_segments_per_link": replay.segments_per_link,
            **replay.contact_metrics(),
            "solve_time_s": solve_time_s,
            "starts": len(results),
            "starts_converged": int(sum(r.converged for r in results)),
            "chosen_start": best.index,
            "seed": problem.seed,
        },
        "starts": [{"index": r.index, "converged": r.converged, "status": r.design.status,
                    "objective": r.design.objective, "iterations": r.design.iterations,
                    "mean_spatial_error_mm": r.replay.mean_spatial_error_mm,
                    "stable_throughout": r.replay.stable_throughout,
                    "robust_objective_mm": r.objective_value, "seconds": r.seconds}
                   for r in results],
    }
    if extra:
        sol.update(extra)
    return sol


def lumen_replay(problem, directions, schedule, path_points_world, condition=None, segments_per_link: int = 10):
    """The replay of a design in its problem's lumen, with the wall (docs/replay.md)."""
    from .design.chain import chain_design
    from .simulate.contact import lumen_contact
    from .simulate.replay import replay

    chain = chain_design(problem, directions)
    contact = lumen_contact(problem.lumen, path_points_world, problem.robot.diameter_m,
                            chain.k_bar * chain.link_length_m)
    return replay(chain, schedule, segments_per_link, path_points_world, condition=condition, contact=contact)


@dataclass(frozen=True)
class LoadedSolution:
    """What a replay needs from a solution file, checked."""

    name: str
    n_links: int
    link_length_m: float
    joint_stiffness: np.ndarray  # (N, 3)
    moments_body_Am2: np.ndarray  # (N, 3)
    base_origin_m: np.ndarray
    base_rotation: np.ndarray
    path_points_m: np.ndarray | None
    schedule: list
    lumen: object = None  # mcr_opt.lumen.Lumen, or None
    diameter_m: float | None = None  # the robot's, when the file has it (a lumen needs it)


def load_solution(path) -> LoadedSolution:
    """Read a solution file; any missing or bad value raises InputError naming the key."""
    doc = read_json(path, FORMAT, VERSION)
    robot = doc.get("robot")
    if not isinstance(robot, dict):
        raise InputError(path, "robot", "is required (a table)")
    n = check_number(robot.get("n_links"), path, "robot.n_links", integer=True, min=1)
    l = check_number(robot.get("link_length_m"), path, "robot.link_length_m", min=0, min_exclusive=True)
    k = check_array(robot.get("joint_stiffness_Nm_per_rad"), path, "robot.joint_stiffness_Nm_per_rad", (n, 3))
    if np.any(k <= 0):
        raise InputError(path, "robot.joint_stiffness_Nm_per_rad", "must be positive")
    m = check_array(robot.get("magnetization_Am2"), path, "robot.magnetization_Am2", (n, 3))
    base = doc.get("base_frame", {})
    if not isinstance(base, dict):
        raise InputError(path, "base_frame", "must be a table")
    origin = check_array(base.get("origin_m", [0, 0, 0]), path, "base_frame.origin_m", (3,))
    rot = check_array(base.get("rotation", np.eye(3).tolist()), path, "base_frame.rotation", (3, 3))
    if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
        raise InputError(path, "base_frame.rotation", "must be a proper rotation matrix")
    pts = None
    if isinstance(doc.get("path"), dict) and "link_points_m" in doc["path"]:
        pts = check_array(doc["path"]["link_points_m"], path, "path.link_points_m", (n + 1, 3))
    rows = doc.get("schedule")
    if not isinstance(rows, list) or not rows:
        raise InputError(path, "schedule", "must be a non-empty list of rows")
    schedule = []
    for i, row in enumerate(rows):
        if not isinstance(row, dict):
            raise InputError(path, f"schedule[{i}]", "must be a table")
        s = check_number(row.get("insertion_m"), path, f"schedule[{i}].insertion_m", min=0, max=n * l * (1 + 1e-9))
        B = check_array(row.get("field_T"), path, f"schedule[{i}].field_T", (3,))
        schedule.append((s, B))
    from .lumen import lumen_from_json

    lumen = lumen_from_json(doc.get("lumen"), n + 1, path)
    diameter = None
    if "diameter_m" in robot or lumen is not None:
        diameter = check_number(robot.get("diameter_m"), path, "robot.diameter_m", min=0, min_exclusive=True)
    if lumen is not None:
        if pts is None:
            raise InputError(path, "lumen", "needs path.link_points_m (the lumen is around the path)")
        if np.any(lumen.radius_m <= diameter / 2):
            raise InputError(path, "lumen.radius_mm", f"must exceed the robot's radius ({diameter / 2e-3:g} mm)")
    return LoadedSolution(str(doc.get("problem", "")), n, l, k, m, origin, rot, pts, schedule, lumen, diameter)
