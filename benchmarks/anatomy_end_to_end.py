"""A 3-D duct designed end to end from its surface mesh (docs/anatomy.md):

    mcr-opt centerline duct.stl --start X Y Z --end X Y Z --base-frame -o centerline.csv
    mcr-opt plan centerline.csv --problem duct3d.toml -o path.toml
    mcr-opt solve duct3d.toml -o design --no-figures --workers 2
    mcr-opt phantom duct3d.toml -o phantom.stl

The duct: the 5 x 10 mm chain of a known 3-D path (bends about both link axes), the
smooth curve through its link points run on 3 mm past the tip, a lumen from the 2.6 mm
papilla at the insertion point to 7 mm (the bile duct's, paper Sec. III-B), swept as a
closed tube, given 0.05 mm vertex noise (a segmentation's) and put in an arbitrary
"scanner" frame (rotated and shifted), so that the centerline must find its way back
into the robot's base frame. The problem is the bile duct's robot with ``[path]
centerline`` = the CSV and ``[lumen]`` taking the CSV's radius column.

Measured: the centerline's distance from the true curve and its radius error, the planned
joint angles against the true ones, and the design's Fig. 8 error and lumen clearance
(the solve's own replay). Writes benchmarks/results/anatomy_end_to_end.json. The solve
took 637 s on the loaded 2-core machine (load average ~6, its NLP built for the first time). Run: ``PYTHONPATH=. python benchmarks/anatomy_end_to_end.py``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import ROOT, write_result  # noqa: E402

from mcr_opt import model  # noqa: E402
from mcr_opt.anatomy import synthetic  # noqa: E402
from mcr_opt.anatomy.tube import sweep_tube  # noqa: E402
from mcr_opt.lumen import smooth_centerline  # noqa: E402

TRUE_Q_DEG = [[0, 0, 0], [8, 25, 0], [-12, 30, 0], [10, 35, 0], [0, 25, 0]]
LINK_MM = 10.0
PAPILLA_MM, DUCT_MM = 1.3, 3.5  # radii
PROBLEM = """name = "duct3d"
description = "A 3-D duct designed from its surface mesh (benchmarks/anatomy_end_to_end.py)."
[robot]
n_links = 5
link_length_mm = 10
diameter_mm = 2.0
core_diameter_mm = 1.0
magnetization_kA_per_m = 100
moduli_kPa = [500, 500, 10000]
[magnetization]
profile = "free"
[field]
max_mT = 30
[path]
centerline = "centerline.csv"
[lumen]
margin_mm = 0.5
[insertion]
increment_mm = 1
[solver]
formulation = "insertion"
seed = 0
"""


def duct_surface():
    """(mesh in the scanner frame, true curve and radius in the base frame, scanner <- base)."""
    q = np.radians(TRUE_Q_DEG)
    links = model.chain_points(q, LINK_MM)
    curve, _ = smooth_centerline(links, 0.0, per_link=100)
    tip_dir = (curve[-1] - curve[-2]) / np.linalg.norm(curve[-1] - curve[-2])
    curve = np.vstack([curve, curve[-1] + np.linspace(0.03, 3.0, 100)[:, None] * tip_dir])
    s = synthetic.arc_length(curve)
    u = np.clip(s / LINK_MM, 0, 1)
    radius = PAPILLA_MM + (DUCT_MM - PAPILLA_MM) * u * u * (3 - 2 * u)
    stations = np.linspace(0, s[-1], int(np.ceil(s[-1] / 0.3)) + 1)
    rings = np.stack([np.interp(stations, s, curve[:, k]) for k in range(3)], axis=1)
    mesh = synthetic.with_vertex_noise(sweep_tube(rings, np.interp(stations, s, radius), 48), 0.05, seed=7)
    rot = _rotation([0.3, -0.5, 0.8], 1.1)
    shift = np.array([112.0, -48.0, 260.0])  # a scanner's coordinates, mm
    mesh.apply_transform(np.block([[rot, shift[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]]))
    return mesh, curve, radius, rot, shift


def _rotation(axis, angle):
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def mcr_opt(*args, cwd):
    t0 = time.perf_counter()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    run = subprocess.run([sys.executable, "-m", "mcr_opt", *args], cwd=cwd, env=env, capture_output=True, text=True)
    if run.returncode:
        raise SystemExit(f"mcr-opt {' '.join(args)} failed ({run.returncode}): {run.stderr}")
    return run.stdout, time.perf_counter() - t0


def main():
    load = os.getloadavg()
    mesh, curve, radius, rot, shift = duct_surface()
    start, end = rot @ curve[0] + shift, rot @ curve[-1] + shift
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        mesh.export(tmp / "duct.stl")
        (tmp / "duct3d.toml").write_text(PROBLEM)
        fmt = lambda p: [f"{v:.3f}" for v in p]  # noqa: E731
        cl_args = ["centerline", "duct.stl", "--start", *fmt(start), "--end", *fmt(end), "--base-frame",
                   "-o", "centerline.csv"]
        cl_out, cl_time = mcr_opt(*cl_args, cwd=tmp)
        table = np.loadtxt(tmp / "centerline.csv", delimiter=",", skiprows=1)
        base_pts, base_rad = table[:, :3], table[:, 3]
        # the centerline against the truth, in the base frame the command chose
        import tomllib

        frame = tomllib.loads(cl_out[cl_out.index("[base_frame]"):cl_out.index("wrote")])["base_frame"]
        R, o = np.array(frame["rotation"]), np.array(frame["origin_mm"])
        scanner_pts = o + base_pts @ R.T
        true_scanner = curve @ rot.T + shift
        d, r_true = synthetic.distance_to_curve(scanner_pts, true_scanner, radius)
        s = synthetic.arc_length(base_pts)
        keep = (s > 2 * DUCT_MM) & (s < s[-1] - 2 * DUCT_MM)
        # the base frame found vs the true one (true: scanner <- base = rot, origin = shift)
        z_err_deg = float(np.degrees(np.arccos(np.clip(R[:, 2] @ rot[:, 2], -1, 1))))
        plan_out, plan_time = mcr_opt("plan", "centerline.csv", "--problem", "duct3d.toml", "-o", "path.toml",
                                      cwd=tmp)
        from mcr_opt.problem_reader import load_problem

        problem = load_problem(tmp / "duct3d.toml", check_solver_options=False)
        planned_points = model.chain_points(problem.path_joint_angles_rad, LINK_MM)
        true_points = model.chain_points(np.radians(TRUE_Q_DEG), LINK_MM)
        # compare link points in the scanner frame (the two base frames differ by a twist about z)
        link_err = np.linalg.norm((o + planned_points @ R.T) - (shift + true_points @ rot.T), axis=1)
        solve_out, solve_time = mcr_opt("solve", "duct3d.toml", "-o", "design", "--no-figures", "--no-progress",
                                        "--workers", "2", cwd=tmp)
        sol = json.loads((tmp / "design" / "solution.json").read_text())
        ph_out, ph_time = mcr_opt("phantom", "duct3d.toml", "-o", "phantom.stl", "--base-mm", "2", cwd=tmp)
        import trimesh

        phantom = trimesh.load_mesh(tmp / "phantom.stl")
    m = sol["metrics"]
    result = {
        "commands": ["mcr-opt " + " ".join(cl_args),
                     "mcr-opt plan centerline.csv --problem duct3d.toml -o path.toml",
                     "mcr-opt solve duct3d.toml -o design --no-figures --no-progress --workers 2",
                     "mcr-opt phantom duct3d.toml -o phantom.stl --base-mm 2"],
        "duct": {"true_joint_angles_deg": TRUE_Q_DEG, "link_length_mm": LINK_MM, "papilla_radius_mm": PAPILLA_MM,
                 "duct_radius_mm": DUCT_MM, "vertex_noise_mm": 0.05, "faces": int(len(mesh.faces))},
        "centerline": {"points": int(len(base_pts)), "length_mm": float(s[-1]),
                       "max_step_mm": float(np.max(np.diff(s))),
                       "error_mm": {"max": float(d[keep].max()), "median": float(np.median(d[keep]))},
                       "radius_error_mm": {"max": float(np.abs(base_rad - r_true)[keep].max()),
                                           "median": float(np.median(np.abs(base_rad - r_true)[keep]))},
                       "compared_between_arc_mm": [2 * DUCT_MM, float(s[-1] - 2 * DUCT_MM)],
                       "entry_direction_error_deg": z_err_deg,
                       "insertion_point_error_mm": float(np.linalg.norm(o - shift)), "time_s": cl_time},
        "plan": {"link_point_error_mm": [float(x) for x in link_err], "time_s": plan_time,
                 "lumen_radius_at_link_points_mm": [float(x) * 1e3 for x in problem.lumen.radius_m]},
        "design": {"mean_spatial_error_mm": m["mean_spatial_error_mm"], "min_clearance_mm": m.get("min_clearance_mm"),
                   "contact_free": m.get("contact_free"), "stable_throughout": m.get("stable_throughout"),
                   "max_twist_deg": m.get("max_twist_deg"), "starts": m.get("starts"),
                   "starts_converged": m.get("starts_converged"), "time_s": solve_time},
        "phantom": {"watertight": bool(phantom.is_watertight), "volume_mm3": float(phantom.volume),
                    "faces": int(len(phantom.faces)), "time_s": ph_time},
        "printed": {"centerline": cl_out.splitlines()[0], "solve_tail": solve_out.splitlines()[-3:]},
    }
    print(json.dumps({k: result[k] for k in ("centerline", "plan", "design", "phantom")}, indent=1))
    write_result("anatomy_end_to_end", result, load)


if __name__ == "__main__":
    main()
