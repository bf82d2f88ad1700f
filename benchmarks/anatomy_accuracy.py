"""Centerline accuracy on surfaces with a known answer (docs/anatomy.md, "Accuracy").

The stenosed helix duct (radius 1.0-2.3 mm, bend radius 7.5 mm, stenosis at 18 mm of
arc) and the bifurcation (trunk 2.5 mm, daughters 2.0 and 1.6 mm; the route from the
trunk into the thinner daughter), each clean and with 0.05 mm Gaussian vertex noise per
axis: the distance of the centerline from the true curve and the radius error, one
radius from the capped ends (and, for the bifurcation, 5 mm from the junction) left
out, and where the narrowest point was found. With ``--vmtk PYTHON`` (a Python >= 3.12
that has vmtk 1.5) the same surfaces go through vmtkcenterlines for comparison.
Writes benchmarks/results/anatomy_accuracy.json.
Run: ``PYTHONPATH=. python benchmarks/anatomy_accuracy.py [--vmtk /path/to/python3.12]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import write_result  # noqa: E402

from mcr_opt.anatomy import synthetic  # noqa: E402
from mcr_opt.anatomy.centerline import extract_centerline  # noqa: E402

SKIP_MM = 2.5
STENOSIS_AT_MM = 18.0

VMTK_SCRIPT = """
import sys, time, numpy as np
from vmtk import vmtkscripts
from vtk.util.numpy_support import vtk_to_numpy
src, out, sx, sy, sz, ex, ey, ez = sys.argv[1:]
r = vmtkscripts.vmtkSurfaceReader(); r.InputFileName = src; r.Execute()
t0 = time.perf_counter()
c = vmtkscripts.vmtkCenterlines(); c.Surface = r.Surface
c.SeedSelectorName = "pointlist"; c.SourcePoints = [float(sx), float(sy), float(sz)]
c.TargetPoints = [float(ex), float(ey), float(ez)]; c.AppendEndPoints = 0; c.Resampling = 1
c.ResamplingStepLength = 0.25; c.Execute()
pts = vtk_to_numpy(c.Centerlines.GetPoints().GetData())
rad = vtk_to_numpy(c.Centerlines.GetPointData().GetArray("MaximumInscribedSphereRadius"))
np.savetxt(out, np.column_stack([pts, rad]), delimiter=",")
print("\\nVMTK_TIME", time.perf_counter() - t0)
"""


def cases():
    helix = synthetic.helix_duct()
    bif = synthetic.bifurcation()
    for noise in (0.0, 0.05):
        for name, duct, which in (("helix", helix, 0), ("bifurcation", bif, 1)):
            mesh = duct.mesh if not noise else synthetic.with_vertex_noise(duct.mesh, noise, seed=1)
            yield f"{name}{'_noisy' if noise else ''}", mesh, duct, which


def score(name, points, radius, duct, which):
    curve, true_r = duct.curves[which], duct.radii[which]
    d, r = synthetic.distance_to_curve(points, curve, true_r)
    s = synthetic.arc_length(points)
    keep = (s > SKIP_MM) & (s < s[-1] - SKIP_MM)
    if name.startswith("bifurcation"):
        keep &= np.linalg.norm(points - [0.0, 0.0, 20.0], axis=1) > 5.0
    er = np.abs(radius - r)
    if not keep.any():
        return {"failed": f"{len(points)} points, none of them away from the ends and the junction"}
    out = {"error_mm": {"max": float(d[keep].max()), "median": float(np.median(d[keep]))},
           "radius_error_mm": {"max": float(er[keep].max()), "median": float(np.median(er[keep]))},
           "points": int(len(points)), "compared": int(keep.sum())}
    if name.startswith("helix"):
        i = np.flatnonzero(keep)[np.argmin(radius[keep])]
        true = curve[np.searchsorted(synthetic.arc_length(curve), STENOSIS_AT_MM)]
        out["stenosis_found_mm_from_true"] = float(np.linalg.norm(points[i] - true))
        out["stenosis_radius_mm"] = float(radius[i])
    return out


def run_vmtk(python, mesh, a, b, name, duct, which):
    """vmtkcenterlines (pointlist seeds at a and b) on the mesh, scored like ours."""
    with tempfile.TemporaryDirectory() as tmp:
        stl, csv = Path(tmp) / "duct.stl", Path(tmp) / "vmtk.csv"
        mesh.export(stl)
        run = subprocess.run([python, "-c", VMTK_SCRIPT, str(stl), str(csv), *map(str, a), *map(str, b)],
                             capture_output=True, text=True, timeout=600)
        table = np.loadtxt(csv, delimiter=",", ndmin=2) if csv.exists() else np.zeros((0, 4))
    if run.returncode or len(table) < 10:
        why = [ln for ln in (run.stdout + run.stderr).splitlines() if "Target not reached" in ln or "Error" in ln]
        return {"failed": f"{len(table)} points" + (f"; {why[-1].split('|')[-1].strip()}" if why else "")}
    pts, rad = table[:, :3], table[:, 3]
    if np.linalg.norm(pts[0] - a) > np.linalg.norm(pts[-1] - a):
        pts, rad = pts[::-1], rad[::-1]
    return {**score(name, pts, rad, duct, which), "time_s": float(run.stdout.split("VMTK_TIME")[-1]),
            "end_points_mm": [pts[0].tolist(), pts[-1].tolist()]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--vmtk", metavar="PYTHON", help="a Python with vmtk, for the comparison")
    args = ap.parse_args()
    load = os.getloadavg()
    results = {}
    for name, mesh, duct, which in cases():
        a, b = duct.curves[which][0], duct.curves[which][-1]
        line = extract_centerline(mesh, a, b)
        results[name] = {"mcr_opt": {**score(name, line.points_mm, line.radius_mm, duct, which),
                                     "time_s": line.report["time_s"]}}
        if args.vmtk:
            results[name]["vmtk"] = run_vmtk(args.vmtk, mesh, a, b, name, duct, which)
            if "failed" in results[name]["vmtk"]:
                # VMTK's Delaunay degenerates on the exactly co-circular rings of a swept tube;
                # a 0.001 mm jitter (far below any accuracy here) is the usual way out
                jittered = synthetic.with_vertex_noise(mesh, 0.001, seed=2)
                results[name]["vmtk_jitter_0.001mm"] = run_vmtk(args.vmtk, jittered, a, b, name, duct, which)
        print(name, results[name])
    # the surface smoothing's two choices, measured: no smoothing on the noisy helix, and
    # trimesh's plain Taubin filter (long edges not held) on the clean bifurcation
    import trimesh

    helix, bif = synthetic.helix_duct(), synthetic.bifurcation()
    noisy = synthetic.with_vertex_noise(helix.mesh, 0.05, seed=1)
    line = extract_centerline(noisy, helix.curves[0][0], helix.curves[0][-1], smoothing=0)
    results["helix_noisy_unsmoothed"] = {"mcr_opt": score("helix", line.points_mm, line.radius_mm, helix, 0)}
    plain = bif.mesh.copy()
    trimesh.smoothing.filter_taubin(plain, lamb=0.5, nu=0.53, iterations=20)
    line = extract_centerline(plain, bif.curves[1][0], bif.curves[1][-1], smoothing=0)
    results["bifurcation_plain_taubin"] = {"mcr_opt": score("bifurcation", line.points_mm, line.radius_mm, bif, 1)}
    print({k: results[k] for k in ("helix_noisy_unsmoothed", "bifurcation_plain_taubin")})
    write_result("anatomy_accuracy", {"cases": results, "skip_mm": SKIP_MM,
                                      "vmtk": "vmtk 1.5.2 (Python 3.12)" if args.vmtk else None}, load)


if __name__ == "__main__":
    main()
