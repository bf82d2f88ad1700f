"""Scaling: design and replay time for 5, 10 and 20 links on a path of the same shape.

The bile-duct path (joint angles 0, 30, 50, 60, 40 deg about y on 5 x 10 mm links) is
spread over N links of 50/N mm: each of the five joints becomes N/5 joints of 5/N of its
angle, so the total bend stays 180 deg and the robot 50 mm long. The increment is
link length / 10, so the replay keeps 10 segments per link (the replay's default,
docs/conventions.md): 10 N segments and 10 N schedule rows.

Design: the default formulation, ``insertion``, nominal (no ``[robust]`` table), fields
``steps``, one start (the multistart's first), in this process. Timed apart, each on an
empty NLP cache of this run's own (``MCR_OPT_CACHE``, a temporary folder):

- stage 1's residual NLP (with its link-level stability margin) built, and then loaded
  from the cache (what every later solve of that shape pays);
- the rest of the formulation (the insertion NLP and models), with stage 1 loaded;
- the eigenvalue-gradient Function of the 10 N-segment chain (built on the first solve);
- one start: stage 1's solve, then stage 2 (the insertion NLP, at most
  ``--max-evaluations`` IPOPT iterations, the formulation's default 30 unless given).

Replay: the replay call on that design's schedule at 10 segments per link.
Growth exponents: least squares of log(time) on log(N).

    python benchmarks/scaling.py [--links 5 10 20] [--max-evaluations E]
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
from scipy.stats import qmc

from mcr_opt.design import nlp_cache
from mcr_opt.design.chain import chain_design
from mcr_opt.design.eigen import eigen_directional
from mcr_opt.design.formulations import formulation_for, settle
from mcr_opt.design.insertion import STAGE1_MARGIN
from mcr_opt.design.paths import path_points_world
from mcr_opt.design.residual import ResidualNLP
from mcr_opt.problem_files import load_problem
from mcr_opt.simulate.replay import replay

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


def design_problem(problem, max_evaluations):
    return settle(dataclasses.replace(problem, formulation="insertion", field_parametrization="steps",
                                      robust=None, starts=1, workers=1, max_evaluations=max_evaluations))


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def measure(problem) -> dict:
    """One size: the builds, one start of ``insertion``, the replay (see the module docstring)."""
    built = nlp_cache.STATS["built"]
    _, stage1_build = timed(lambda: ResidualNLP(problem, STAGE1_MARGIN))
    assert nlp_cache.STATS["built"] == built + 1, "stage 1 was not built (the cache was not empty)"
    loaded = nlp_cache.STATS["loaded"]
    _, stage1_load = timed(lambda: ResidualNLP(problem, STAGE1_MARGIN))
    form, form_s = timed(lambda: formulation_for(problem))
    assert nlp_cache.STATS["loaded"] == loaded + 2, "stage 1 was not loaded from the cache"
    n_total = problem.robot.n_links * problem.segments_per_link
    _, eigen_s = timed(lambda: eigen_directional(n_total))
    sample = qmc.LatinHypercube(d=form.sample_dim, seed=problem.seed).random(1)[0]  # start_samples' first
    result, solve_s = timed(lambda: form.solve(form.start(sample)))
    chain, path = chain_design(problem, result.directions), path_points_world(problem)
    rep, replay_s = timed(lambda: replay(chain, result.schedule, 10, path))
    return {"stage1_build_s": stage1_build, "stage1_load_s": stage1_load,
            "formulation_warm_s": form_s, "eigen_function_s": eigen_s,
            "solve_one_start_s": solve_s, "iterations": result.iterations, "status": result.status,
            "converged": result.converged, "replay_s": replay_s, "replay_rows": len(result.schedule),
            "replay_mean_error_mm": rep.mean_spatial_error_mm, "stable_throughout": rep.stable_throughout,
            "max_evaluations": problem.max_evaluations}


def exponent(ns, ts) -> float | None:
    ns, ts = np.asarray(ns, float), np.asarray(ts, float)
    ok = np.isfinite(ts) & (ts > 0)
    if ok.sum() < 2:
        return None
    return float(np.polyfit(np.log(ns[ok]), np.log(ts[ok]), 1)[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--links", type=int, nargs="+", default=[5, 10, 20])
    ap.add_argument("--max-evaluations", type=int, default=None,
                    help="IPOPT iterations of stage 2 (default: the formulation's own, 30)")
    args = ap.parse_args()
    load = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["MCR_OPT_CACHE"] = str(Path(tmp) / "cache")  # empty: every build is cold
        for n in args.links:
            problem = design_problem(make_problem(n, tmp), args.max_evaluations)
            row = {"n_links": n, "link_length_mm": 50 / n, "increment_mm": 5 / n, **measure(problem)}
            rows.append(row)
            print(f"N={n:3d}: stage 1 build {row['stage1_build_s']:.3f} s (load {row['stage1_load_s']:.3f} s), "
                  f"rest of the formulation {row['formulation_warm_s']:.3f} s, eigen Function "
                  f"{row['eigen_function_s']:.3f} s; one start {row['solve_one_start_s']:.2f} s "
                  f"({row['iterations']} iterations, {row['status']}); replay {row['replay_s']:.3f} s "
                  f"({row['replay_rows']} rows, {row['replay_mean_error_mm']:.2f} mm, "
                  f"{'stable' if row['stable_throughout'] else 'UNSTABLE'})", flush=True)
    ns = [r["n_links"] for r in rows]
    fits = {key: exponent(ns, [r[key] for r in rows])
            for key in ("stage1_build_s", "stage1_load_s", "formulation_warm_s", "solve_one_start_s", "replay_s")}
    print("growth exponents (time ~ N^p, log-log least squares; goal p <= 3): "
          + ", ".join(f"{k} {v:.2f}" for k, v in fits.items() if v is not None))
    write_result("scaling", {"formulation": "insertion", "field": "steps", "robust": None, "starts": 1,
                             "rows": rows, "exponents": fits, "goal_exponent": 3}, load)


if __name__ == "__main__":
    main()
