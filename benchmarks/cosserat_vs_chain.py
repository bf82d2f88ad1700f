"""The chain and the Cosserat rod side by side on the shipped ducts (docs/cosserat.md).

For each problem, its solution (``results/cosserat_<name>.solution.json``; made with
``mcr-opt solve problems/<name>.toml --workers 1`` when absent) is replayed with
``mcr-opt simulate`` in the chain (the default model) and in the rod, frictionless and at
mu = 0.1 and 0.3, each in its own process on one core (``taskset -c 0`` where there is
one; PyElastica is single-threaded), its wall-clock taken around the whole command.
Recorded per run: the Fig. 8 error and its steps, stable throughout, the smallest
clearance, the largest wall force (and friction), and, rod against chain, the largest
distance of the 1 mm stations at every whole-link row; for the rod, the time steps and
where they went (field ramps, pushes, relaxations).

Convergence (``--halving``, on the first problem, frictionless): the rod replayed again
with the time step, the damping, and the rest tolerance each halved, through the API
(``replay_rod`` with other :class:`~mcr_opt.replay.cosserat.RodSettings`); the largest
change of any station at any whole-link row, and of the Fig. 8 error.

``--flags "--stiffness-scale 0.9" --name cosserat_vs_chain_stiffness-10``: every replay
under a rig error (here the bile design's one that touches the wall), into another file.

    python benchmarks/cosserat_vs_chain.py [--problems bile_duct pancreatic_duct]
        [--friction 0.1 0.3] [--halving] [--flags "..."] [--name NAME]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RESULTS, ROOT, recorded_path, write_result  # noqa: E402


def _cmd(*args):
    pin = ["taskset", "-c", "0"] if shutil.which("taskset") else []
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "NUMBA_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    # from the repository root, so that the paths a solution records (its centerline) are relative to it
    out = subprocess.run([*pin, sys.executable, "-m", "mcr_opt", *args], env=env, capture_output=True, text=True,
                         cwd=ROOT)
    if out.returncode:
        raise SystemExit(f"mcr-opt {' '.join(args)} failed:\n{out.stderr}")
    return time.perf_counter() - t0, out.stdout


def solution_for(name: str) -> Path:
    path = RESULTS / f"cosserat_{name}.solution.json"
    if not path.exists():
        with tempfile.TemporaryDirectory() as tmp:
            _cmd("solve", f"problems/{name}.toml", "-o", tmp, "--workers", "1", "--no-progress",
                 "--no-figures")
            shutil.copy(Path(tmp) / "solution.json", path)
    return path


def whole_link_rows(sim: dict, link_m: float, n_links: int) -> dict:
    out = {}
    for f in sim["frames"]:
        t = f["insertion_m"] / link_m
        if abs(t - round(t)) < 1e-6 and 1 <= round(t) <= n_links:
            out[int(round(t))] = np.asarray(f["points_m"])
    return out


def summary(sim: dict, seconds: float) -> dict:
    m = sim["metrics"]
    row = {"mean_spatial_error_mm": m["mean_spatial_error_mm"], "step_mean_error_mm": m["step_mean_error_mm"],
           "stable_throughout": m["stable_throughout"], "min_clearance_mm": m["min_clearance_mm"],
           "contact_free": m["contact_free"], "max_contact_force_mN": m["max_contact_force_mN"],
           "max_twist_deg": m["max_twist_deg"], "wall_clock_s": seconds}
    friction = [f.get("friction_mN") for f in sim["frames"] if f.get("friction_mN") is not None]
    if friction:
        row["max_friction_mN"] = max(friction)
    if "rod" in sim:
        row["rod"] = sim["rod"]
    return row


def compare(a: dict, b: dict, link_m: float, n_links: int) -> dict:
    """Largest distance between the two replays' stations, per whole-link row [mm]."""
    ra, rb = whole_link_rows(a, link_m, n_links), whole_link_rows(b, link_m, n_links)
    per = {t: 1e3 * float(np.max(np.linalg.norm(ra[t] - rb[t], axis=1))) for t in sorted(ra) if t in rb}
    return {"max_station_distance_mm_per_link_row": per, "max_station_distance_mm": max(per.values()),
            "fig8_error_difference_mm": a["metrics"]["mean_spatial_error_mm"] - b["metrics"]["mean_spatial_error_mm"]}


def halving(sol_path: Path, base: dict) -> dict:
    from dataclasses import replace
    from types import SimpleNamespace

    sys.path.insert(0, str(ROOT))
    from mcr_opt.replay.request import lumen_contact_of as _contact
    from mcr_opt.replay.cosserat import RodDesign, RodSettings, replay_rod
    from mcr_opt.replay.chain import design_from_solution
    from mcr_opt.solution import load_solution

    sol = load_solution(sol_path)
    design, schedule, path = design_from_solution(sol)
    contact = _contact(SimpleNamespace(lumen=None, wall=None, solution=str(sol_path)), sol, design)
    rod = RodDesign(design, sol.diameter_m, sol.environment.robot_density_kg_per_m3)
    default = RodSettings()
    out = {}
    for label, settings in (("time_step_halved", replace(default, cfl=default.cfl / 2)),
                            ("damping_halved", replace(default, damping_ratio=default.damping_ratio / 2)),
                            ("rest_tolerance_halved", replace(default, rest_tol_m=default.rest_tol_m / 2))):
        t0 = time.perf_counter()
        result, stats = replay_rod(rod, schedule, 10, path, contact=contact, settings=settings)
        doc = {**result.to_json()}
        c = compare(doc, base, sol.link_length_m, sol.n_links)
        out[label] = {"settings": settings.to_json(), "wall_clock_s": time.perf_counter() - t0,
                      "steps": stats["steps"], "max_station_change_mm": c["max_station_distance_mm"],
                      "fig8_error_change_mm": c["fig8_error_difference_mm"],
                      "min_clearance_mm": doc["metrics"]["min_clearance_mm"]}
        print(label, json.dumps(out[label]), flush=True)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", nargs="+", default=["bile_duct", "pancreatic_duct"])
    ap.add_argument("--friction", type=float, nargs="*", default=[0.1, 0.3])
    ap.add_argument("--halving", action="store_true")
    ap.add_argument("--flags", default="", help="more simulate flags for every replay (a rig error)")
    ap.add_argument("--name", default="cosserat_vs_chain", help="results/NAME.json")
    args = ap.parse_args(argv)
    flags = args.flags.split()
    load = os.getloadavg()
    report = {"command": "python benchmarks/cosserat_vs_chain.py " + " ".join(argv or sys.argv[1:]),
              "simulate_flags": flags, "problems": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.problems:
            sol_path = solution_for(name)
            sol = json.loads(sol_path.read_text())
            link_m, n_links = sol["robot"]["link_length_m"], sol["robot"]["n_links"]
            runs = {}
            sims = {}
            for label, extra in [("chain", []), ("cosserat_mu0", ["--model", "cosserat"])] + [
                    (f"cosserat_mu{mu:g}", ["--model", "cosserat", "--friction", str(mu)]) for mu in args.friction]:
                out = Path(tmp) / f"{name}_{label}.json"
                seconds, stdout = _cmd("simulate", str(sol_path), "-o", str(out), *extra, *flags)
                sims[label] = json.loads(out.read_text())
                runs[label] = summary(sims[label], seconds)
                if label != "chain":
                    runs[label]["vs_chain"] = compare(sims[label], sims["chain"], link_m, n_links)
                print(name, label, stdout.strip().splitlines()[-2 if "lumen" in stdout else -1], flush=True)
            entry = {"solution": recorded_path(sol_path), "runs": runs}
            if args.halving and name == args.problems[0]:
                entry["halving"] = halving(sol_path, sims["cosserat_mu0"])
            report["problems"][name] = entry
            write_result(args.name, report, load)  # after every problem: a partial run keeps its rows


if __name__ == "__main__":
    main()
