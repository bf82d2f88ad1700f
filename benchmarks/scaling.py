"""Scaling: solve and replay time for 5, 10, 20 and 40 links on a path of the same shape.

The bile-duct path (joint angles 0, 30, 50, 60, 40 deg about y on 5 x 10 mm links) is
spread over N links of 50/N mm: each of the five joints becomes N/5 joints of 5/N of its
angle, so the total bend stays 180 deg and the robot 50 mm long. The increment is
link length / 10, so the replay keeps 10 segments per link (the replay's default, docs/conventions.md):
10 N segments and 10 N schedule rows.

Solve: the ``residual`` formulation (IPOPT; NLP build and the solve of ``--starts``
starts, timed apart). Replay: the replay of that design's schedule at 10 segments per
link. The default ``continuation`` formulation is timed for one start at the sizes in
``--continuation`` (default 5 links only: it takes minutes per start there already).
Growth exponents: least squares of log(time) on log(N).

    python benchmarks/scaling.py [--links 5 10 20 40] [--starts 1] [--continuation 5]
"""

from __future__ import annotations

import mcr_opt  # noqa: F401  first: one BLAS thread, set before numpy loads OpenBLAS
import argparse
import dataclasses
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from mcr_opt.design import multistart as ms
from mcr_opt.design.residual import ResidualNLP
from mcr_opt.design.schedule import interpolated_schedule
from mcr_opt.problem_files import load_problem

from common import write_result

BILE_DEG = [0, 30, 50, 60, 40]


def make_problem(n: int, folder) -> "mcr_opt.problem.Problem":
    """The bile-duct bend on n links (n a multiple of 5), written as a problem file and read."""
    if n % 5:
        raise ValueError("n must be a multiple of 5")
    angles = [[0, BILE_DEG[j * 5 // n] * 5 / n, 0] for j in range(n)]
    link = 50.0 / n
    text = f"""name = "bile_duct_{n}"
[robot]
n_links = {n}
link_length_mm = {link!r}
diameter_mm = 2.0
core_diameter_mm = 1.0
magnetization_kA_per_m = 100
moduli_kPa = [500, 500, 10000]
[path]
joint_angles_deg = {angles}
[insertion]
increment_mm = {link / 10!r}
[solver]
seed = 0
"""
    path = Path(folder) / f"bile_duct_{n}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return load_problem(path)


def solve_residual(problem, starts: int):
    """(best design, NLP build seconds, solve seconds for all starts)."""
    problem = dataclasses.replace(problem, formulation="residual", starts=starts, workers=1)
    t0 = time.perf_counter()
    nlp = ResidualNLP(problem)
    build = time.perf_counter() - t0
    samples = ms.start_samples(problem) if starts > 0 else None
    t0 = time.perf_counter()
    designs = [nlp.solve(nlp.start(s)) for s in samples]
    solve = time.perf_counter() - t0
    return min(designs, key=lambda d: d.objective), build, solve


def replay_time(problem, design):
    schedule = interpolated_schedule(problem, design.step_fields_T)
    t0 = time.perf_counter()
    result = ms.replay_schedule(problem, design.directions, schedule, segments=10)
    return time.perf_counter() - t0, result.mean_spatial_error_mm, len(schedule)


def exponent(ns, ts) -> float | None:
    ns, ts = np.asarray(ns, float), np.asarray(ts, float)
    ok = np.isfinite(ts) & (ts > 0)
    if ok.sum() < 2:
        return None
    return float(np.polyfit(np.log(ns[ok]), np.log(ts[ok]), 1)[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--links", type=int, nargs="+", default=[5, 10, 20, 40])
    ap.add_argument("--starts", type=int, default=1)
    ap.add_argument("--continuation", type=int, nargs="*", default=[5],
                    help="sizes at which to time one start of the default formulation")
    ap.add_argument("--max-replay-s", type=float, default=150.0,
                    help="skip replays at larger sizes once one took longer than this")
    args = ap.parse_args()
    load = os.getloadavg()
    rows = []
    skip_replay = False
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.links:
            problem = make_problem(n, tmp)
            design, build, solve = solve_residual(problem, args.starts)
            row = {"n_links": n, "link_length_mm": 50 / n, "increment_mm": 5 / n,
                   "nlp_build_s": build, "solve_s": solve, "solve_per_start_s": solve / args.starts,
                   "objective": design.objective}
            if not skip_replay:
                t, err, n_rows = replay_time(problem, design)
                row.update(replay_s=t, replay_rows=n_rows, replay_mean_error_mm=err)
                skip_replay = t > args.max_replay_s
            if n in args.continuation:
                p = dataclasses.replace(problem, starts=1, workers=1)
                t0 = time.perf_counter()
                r = ms.run_start(p, 0, ms.start_samples(p)[0])
                row.update(continuation_start_s=time.perf_counter() - t0,
                           continuation_mean_error_mm=r.replay.mean_spatial_error_mm)
            rows.append(row)
            print(f"N={n:3d}: NLP build {build:7.3f} s, solve {solve:7.3f} s ({args.starts} start(s)), "
                  f"replay {row.get('replay_s', float('nan')):8.3f} s ({row.get('replay_rows', 0)} rows, "
                  f"{row.get('replay_mean_error_mm', float('nan')):.2f} mm)"
                  + (f", continuation start {row['continuation_start_s']:.1f} s" if "continuation_start_s" in row else ""),
                  flush=True)
    ns = [r["n_links"] for r in rows]
    fits = {key: exponent(ns, [r.get(key, np.nan) for r in rows])
            for key in ("nlp_build_s", "solve_s", "replay_s")}
    fits["build_plus_solve_s"] = exponent(ns, [r["nlp_build_s"] + r["solve_s"] for r in rows])
    print("growth exponents (time ~ N^p, log-log least squares; goal p <= 3): "
          + ", ".join(f"{k} {v:.2f}" for k, v in fits.items() if v is not None))
    write_result("scaling", {"starts": args.starts, "rows": rows, "exponents": fits, "goal_exponent": 3}, load)


if __name__ == "__main__":
    main()
