"""Replay speed: ``mcr-opt simulate`` of the 50 mm, 1 mm-increment insertion against the rig's clock.

The rig inserts 50 rows at 2 Hz: 25 s. The replay of the same schedule at 10 segments
per link is timed (i) as a whole process, ``python -m mcr_opt simulate SOL -o SIM``
(interpreter start, imports, reading, replay, writing), (ii) as the ``replay`` call
itself (wall and CPU time, in a fresh interpreter per repetition, after one warm-up
call), and (iii) the interpreter and imports alone; the median of several repetitions
each. The solution comes from ``mcr-opt solve problems/bile_duct.toml --starts 2`` in a
temporary folder (not timed), or ``--solution SOL.json``.

``--compare-with DIR`` times another checkout of the package (``DIR/mcr_opt``, e.g. an
older commit from ``git archive``) the same way, alternating with this one repetition
by repetition so that both see the same machine load.

Scaling (``--scaling-links 5 10 20``, ``--scaling-repeat``): the replay call for longer
robots at 10 segments per link, each the solution's links repeated to N links, inserted
in 10 N rows of 1 mm under the solution's field schedule stretched over them (and scaled
by (N0/N)^2, N0 the solution's links, so that the load parameter m B L^2 / (E I) and with
it the shapes stay alike), for the structured path (the compiled kernel) and, up to
``--dense-max-links``, the dense LAPACK path; medians and minima over fresh interpreters.
Its cost per row and free joint shows the growth ~ rows x joints.

Contact (``--lumen PROBLEM.toml ...``): the replay call of the same solution plain and in
each problem's lumen with its wall (docs/replay.md, "Lumen and contact"), alternating in
one interpreter per repetition after a warm-up of each; a lumen the robot touches makes
the rows in contact take the dense Hessian. ``--contact-only`` runs this part alone and
writes ``results/replay_speed_contact.json``.

    python benchmarks/replay_speed.py [--repeat 9] [--solution SOL.json] [--compare-with DIR]
        [--scaling-links 5 10 20] [--scaling-repeat 3] [--dense-max-links 10]
        [--lumen PROBLEM.toml ...] [--contact-only]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mcr_opt  # noqa: F401  (OPENBLAS_NUM_THREADS=1, also inherited by the subprocesses)
from common import recorded_path, write_result

ROOT = Path(__file__).resolve().parents[1]
RIG_SECONDS = 50 / 2.0  # 50 rows at 2 Hz
GOALS_S = {"process": 0.25, "replay": 0.03}  # >= 100x and >= 800x the rig's 25 s

REPLAY_SNIPPET = """
import sys, time, json
root = sys.argv[1]
if root:
    sys.path.insert(0, root)
import mcr_opt
from mcr_opt.replay.chain import ChainDesign, replay
from mcr_opt.solution import load_solution
sol = load_solution(sys.argv[2])
design = ChainDesign(sol.link_length_m, sol.joint_stiffness, sol.moments_body_Am2, sol.base_rotation, sol.base_origin_m)
replay(design, sol.schedule, 10, sol.path_points_m)  # warm-up: first calls, caches
t0, c0 = time.perf_counter(), time.process_time()
result = replay(design, sol.schedule, 10, sol.path_points_m)
wall, cpu = time.perf_counter() - t0, time.process_time() - c0
import importlib
evaluator = getattr(importlib.import_module("mcr_opt.replay.chain"), "new_evaluator", None)
path = getattr(evaluator(), "name", "dense") if evaluator else "dense"
print(json.dumps({"wall": wall, "cpu": cpu, "error": result.mean_spatial_error_mm, "file": mcr_opt.__file__,
                  "path": path}))
"""


SCALING_SNIPPET = """
import sys, time, json, importlib
import numpy as np
from mcr_opt.replay.chain import ChainDesign, replay
from mcr_opt.replay.lapack import DenseChain
from mcr_opt.solution import load_solution
sol = load_solution(sys.argv[1])
n_links, path_kind = int(sys.argv[2]), sys.argv[3]
module = importlib.import_module("mcr_opt.replay.chain")
if path_kind == "dense":
    module.new_evaluator = DenseChain
elif module.new_evaluator().name != "structured":
    raise SystemExit("the compiled kernel is not available")
reps = -(-n_links // sol.n_links)
design = ChainDesign(sol.link_length_m, np.tile(sol.joint_stiffness, (reps, 1))[:n_links],
                     np.tile(sol.moments_body_Am2, (reps, 1))[:n_links], sol.base_rotation, sol.base_origin_m)
B0 = np.array([b for _, b in sol.schedule])
rows_n = 10 * n_links
s = np.linspace(0.0, len(B0) - 1.0, rows_n)
B = np.column_stack([np.interp(s, np.arange(len(B0)), B0[:, j]) for j in range(3)]) * (sol.n_links / n_links) ** 2
inc = n_links * sol.link_length_m / rows_n
rows = [(inc * (i + 1), B[i]) for i in range(rows_n)]
replay(design, rows, 10)  # warm-up
t0 = time.perf_counter()
result = replay(design, rows, 10)
wall = time.perf_counter() - t0
print(json.dumps({"wall": wall, "rows": rows_n, "joints": 30 * n_links,
                  "row_joints": sum(3 * len(f.joint_angles_rad) for f in result.frames),
                  "all_converged": result.all_converged, "stable_throughout": result.stable_throughout}))
"""


CONTACT_SNIPPET = """
import sys, time, json
import numpy as np
from mcr_opt.problem_reader import load_problem
from mcr_opt.replay.contact import lumen_contact
from mcr_opt.replay.chain import ChainDesign, replay
from mcr_opt.solution import load_solution
sol = load_solution(sys.argv[1])
design = ChainDesign(sol.link_length_m, sol.joint_stiffness, sol.moments_body_Am2, sol.base_rotation, sol.base_origin_m)
lumen = load_problem(sys.argv[2], check_solver_options=False).lumen
contact = lumen_contact(lumen, sol.path_points_m, sol.diameter_m, design.k_bar * design.link_length_m)
cases = {"plain": None, "lumen": contact}
for c in cases.values():
    replay(design, sol.schedule, 10, sol.path_points_m, contact=c)  # warm-up
out = {}
for name, c in cases.items():
    t0 = time.process_time()
    r = replay(design, sol.schedule, 10, sol.path_points_m, contact=c)
    out[name] = time.process_time() - t0
m = r.metrics()
out.update({"min_clearance_mm": m["min_clearance_mm"], "max_contact_force_mN": m["max_contact_force_mN"],
            "rows_in_contact": sum(1 for f in r.frames if f.contact_points), "mean_error_mm": m["mean_spatial_error_mm"]})
print(json.dumps(out))
"""


def contact_case(sol_path, problems, repeat: int) -> list[dict]:
    """The replay call plain and in each problem's lumen (CPU time, medians of ``repeat``)."""
    out = []
    for prob in problems:
        runs = []
        for _ in range(repeat):
            res = subprocess.run([sys.executable, "-c", CONTACT_SNIPPET, str(sol_path), str(Path(prob).resolve())],
                                 env=env(None), capture_output=True, text=True, cwd=tempfile.gettempdir())
            if res.returncode != 0:
                raise SystemExit(f"contact run failed ({prob}): {res.stderr.strip()[-500:]}")
            runs.append(json.loads(res.stdout.strip().splitlines()[-1]))
        plain = statistics.median(r["plain"] for r in runs)
        lumen = statistics.median(r["lumen"] for r in runs)
        row = {"lumen_from": recorded_path(prob, "DIR"), "plain_cpu_s": [r["plain"] for r in runs],
               "lumen_cpu_s": [r["lumen"] for r in runs], "plain_median_s": plain, "lumen_median_s": lumen,
               "ratio": lumen / plain, **{k: runs[0][k] for k in ("min_clearance_mm", "max_contact_force_mN",
                                                                 "rows_in_contact", "mean_error_mm")}}
        out.append(row)
        print(f"  {Path(prob).name}: plain {plain:.3f} s, in the lumen {lumen:.3f} s CPU ({row['ratio']:.2f}x); "
              f"{row['rows_in_contact']} rows in contact, largest wall force {row['max_contact_force_mN']:.2f} mN, "
              f"smallest clearance {row['min_clearance_mm']:.2f} mm")
    return out


def scaling(sol_path, links, repeat: int, dense_max: int) -> list[dict]:
    """The replay call for N-link robots (module docstring), structured and dense paths."""
    out = []
    for n in links:
        for kind in ("structured", "dense"):
            if kind == "dense" and n > dense_max:
                continue
            runs = []
            for _ in range(repeat):
                res = subprocess.run([sys.executable, "-c", SCALING_SNIPPET, str(sol_path), str(n), kind],
                                     env=env(None), capture_output=True, text=True, cwd=tempfile.gettempdir())
                if res.returncode != 0:
                    raise SystemExit(f"scaling run failed ({n} links, {kind}): {res.stderr.strip()[-500:]}")
                runs.append(json.loads(res.stdout.strip().splitlines()[-1]))
            walls = [r["wall"] for r in runs]
            med = statistics.median(walls)
            row = {"n_links": n, "path": kind, "rows": runs[0]["rows"], "joints_full": runs[0]["joints"],
                   "sum_free_joints_over_rows": runs[0]["row_joints"], "replay_s": walls,
                   "replay_median_s": med, "replay_min_s": min(walls),
                   "us_per_row_joint": 1e6 * med / runs[0]["row_joints"],
                   "all_converged": runs[0]["all_converged"], "stable_throughout": runs[0]["stable_throughout"]}
            out.append(row)
            print(f"  {n:3d} links ({row['rows']} rows, {row['joints_full']} joints at full insertion), {kind}: "
                  f"median {med:.4f} s (min {min(walls):.4f}), {row['us_per_row_joint']:.3f} us per row x free joint")
    return out


def env(root: str | None) -> dict:
    e = dict(os.environ)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        e.setdefault(var, "1")
    if root:
        e["PYTHONPATH"] = root + (os.pathsep + e["PYTHONPATH"] if e.get("PYTHONPATH") else "")
    return e


def timed_run(cmd, root=None) -> float:
    t0 = time.perf_counter()
    # cwd: a neutral folder, since ``python -m``/``-c`` put the working directory first on
    # sys.path (from the repository root that would shadow ``root``)
    subprocess.run(cmd, check=True, env=env(root), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                   cwd=tempfile.gettempdir())
    return time.perf_counter() - t0


def replay_call(sol_path, root=None) -> dict:
    out = subprocess.run([sys.executable, "-c", REPLAY_SNIPPET, root or "", str(sol_path)], check=True,
                         env=env(root), capture_output=True, text=True, cwd=tempfile.gettempdir()).stdout
    return json.loads(out.strip().splitlines()[-1])


def measure(sol_path: Path, tmp: Path, root: str | None, tag: str) -> dict:
    """One repetition of the three timings for the package at ``root`` (None: this one)."""
    sim = tmp / f"sim_{tag}.json"
    process = timed_run([sys.executable, "-m", "mcr_opt", "simulate", str(sol_path), "-o", str(sim)], root)
    startup = timed_run([sys.executable, "-c", "import mcr_opt.replay.command, mcr_opt.replay.chain, "
                         "mcr_opt.solution"], root)
    call = replay_call(sol_path, root)
    call["sim_error"] = json.loads(sim.read_text())["metrics"]["mean_spatial_error_mm"]
    return {"process": process, "startup": startup, **call}


def summary(runs: list[dict]) -> dict:
    med = {key: statistics.median(r[key] for r in runs) for key in ("process", "startup", "wall", "cpu")}
    return {
        "process_s": [r["process"] for r in runs], "process_median_s": med["process"],
        "process_min_s": min(r["process"] for r in runs),
        "process_speedup": RIG_SECONDS / med["process"],
        "import_only_s": [r["startup"] for r in runs], "import_only_median_s": med["startup"],
        "replay_s": [r["wall"] for r in runs], "replay_median_s": med["wall"],
        "replay_min_s": min(r["wall"] for r in runs),
        "replay_speedup": RIG_SECONDS / med["wall"],
        "replay_cpu_s": [r["cpu"] for r in runs], "replay_cpu_median_s": med["cpu"],
        "mean_spatial_error_mm": runs[0]["error"], "sim_mean_spatial_error_mm": runs[0]["sim_error"],
        "package": recorded_path(runs[0]["file"], "DIR"), "hessian_path": runs[0]["path"],
    }


def report(label: str, s: dict) -> None:
    print(f"{label}: whole process median {s['process_median_s']:.3f} s (min {s['process_min_s']:.3f}) -> "
          f"{s['process_speedup']:.0f}x "
          f"(goal <= {GOALS_S['process']} s); interpreter + imports {s['import_only_median_s']:.3f} s; "
          f"replay call median {s['replay_median_s']:.3f} s wall (min {s['replay_min_s']:.3f}), "
          f"{s['replay_cpu_median_s']:.3f} s CPU -> "
          f"{s['replay_speedup']:.0f}x (goal <= {GOALS_S['replay']} s; {s['hessian_path']} Hessian); "
          f"mean error {s['mean_spatial_error_mm']:.6f} mm")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=9)
    ap.add_argument("--solution", type=Path, help="an existing solution.json (default: solve bile_duct, 2 starts)")
    ap.add_argument("--compare-with", metavar="DIR", help="another checkout of the package to time alongside")
    ap.add_argument("--scaling-links", type=int, nargs="*", default=[5, 10, 20], metavar="N",
                    help="robot lengths [links] of the scaling runs (none: skip them)")
    ap.add_argument("--scaling-repeat", type=int, default=3)
    ap.add_argument("--dense-max-links", type=int, default=10, help="longest robot also timed on the dense path")
    ap.add_argument("--lumen", nargs="*", default=[], metavar="PROBLEM.toml",
                    help="time the replay in each problem's lumen against the plain replay")
    ap.add_argument("--contact-only", action="store_true", help="only the lumen timings (needs --solution)")
    args = ap.parse_args()
    if args.contact_only:
        if not (args.solution and args.lumen):
            raise SystemExit("--contact-only needs --solution and --lumen")
        load = os.getloadavg()
        print("the replay call, plain and in the lumen (10 segments per link):")
        rows = contact_case(args.solution.resolve(), args.lumen, args.repeat)
        write_result("replay_speed_contact", {"solution": recorded_path(args.solution.resolve(), "DIR"),
                                              "repeat": args.repeat, "cases": rows,
                                              "loadavg_1min_after": os.getloadavg()[0]}, load)
        return
    load = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        solve_s = None
        if args.solution:
            sol_path = args.solution.resolve()
        else:
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "mcr_opt", "solve", str(ROOT / "problems" / "bile_duct.toml"),
                            "--starts", "2", "-o", str(tmp / "sol"), "--no-progress", "--no-figures"],
                           check=True, env=env(None), stdout=subprocess.DEVNULL)
            solve_s = time.perf_counter() - t0
            sol_path = tmp / "sol" / "solution.json"
        rows = len(json.loads(sol_path.read_text())["schedule"])
        load_start = os.getloadavg()
        this, other = [], []
        for _ in range(args.repeat):
            this.append(measure(sol_path, tmp, None, "this"))
            if args.compare_with:
                other.append(measure(sol_path, tmp, str(Path(args.compare_with).resolve()), "other"))
        scaled = []
        if args.scaling_links:
            print("scaling of the replay call (10 segments per link):")
            scaled = scaling(sol_path, args.scaling_links, args.scaling_repeat, args.dense_max_links)
        contact = []
        if args.lumen:
            print("the replay call, plain and in the lumen (10 segments per link):")
            contact = contact_case(sol_path, args.lumen, args.repeat)
        loads = {"before_solve": load[0], "before_timing": load_start[0], "after": os.getloadavg()[0]}

    out = {"rows": rows, "segments_per_link": 10, "rig_seconds": RIG_SECONDS, "solve_s_not_timed": solve_s,
           "solution": str(args.solution) if args.solution else "bile_duct, --starts 2 (solved here)",
           "goals_s": GOALS_S, **summary(this), "scaling": scaled, "contact": contact,
           "loadavg_1min_during": loads}
    print(f"schedule: {rows} rows at 10 segments/link (rig: {RIG_SECONDS:.0f} s)")
    report("this package", out)
    if other:
        out["compared_with"] = summary(other)
        report(f"compared with {args.compare_with}", out["compared_with"])
        print(f"replay call {out['compared_with']['replay_median_s'] / out['replay_median_s']:.2f}x faster, "
              f"whole process {out['compared_with']['process_median_s'] / out['process_median_s']:.2f}x faster")
    write_result("replay_speed", out, load)


if __name__ == "__main__":
    main()
