"""Scaling: design and replay time for 5, 10 and 20 links of 10 mm on a smooth planar bend.

The path is a smooth 180-degree bend about y: joint 0 straight, then 180/(N-1) deg at every
later joint, on N links of 10 mm; the increment is 1 mm (the rig's), so the replay has
10 segments per link: 10 N segments, 10 N schedule rows and up to 30 N joint angles, and
the design has 6 N variables (a direction and a field per link).

Design: the default formulation, ``insertion``, nominal (no ``[robust]`` table), fields
``steps``, one start (the multistart's first), in this process. Timed apart, each on an
empty NLP cache of this run's own (``MCR_OPT_CACHE``, a temporary folder):

- stage 1's residual NLP (with its link-level stability margin) built, and then loaded
  from the cache (what every later solve of that shape pays);
- the rest of the formulation (the insertion NLP and models), with stage 1 loaded;
- the eigenvalue-gradient Function of the 10 N-segment chain (built on the first solve);
- one start: stage 1's solve (also timed alone), then stage 2 (the insertion NLP, at most
  ``--max-evaluations`` IPOPT iterations, the formulation's default 30 unless given; a
  long chain can be capped alone, ``--max-evaluations 20:5``), and the time per stage-2
  iteration (comparable across caps).

A size at which a step fails (before commit cdaa710 CasADi could not build the insertion NLP
at 20 links: std::bad_alloc while forming its Hessian) keeps what was measured before it and
records the error; the replay is then timed on stage 1's design (its first start) instead.
The JSON is rewritten after every size; ``--keep`` keeps the rows of sizes not run now.

Replay: the replay call on that design's schedule at 10 segments per link.
Growth exponents: least squares of log(time) on log(N).

    python benchmarks/scaling.py [--links 5 10 15 20] [--max-evaluations [N:]E ...] [--keep]
"""

from __future__ import annotations

import mcr_opt  # noqa: F401  first: one BLAS thread, set before numpy loads OpenBLAS
import argparse
import dataclasses
import json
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
from mcr_opt.design.two_stage import STAGE1_MARGIN, STAGE1_MAX_ITER
from mcr_opt.design.paths import path_points_world
from mcr_opt.design.residual import ResidualNLP
from mcr_opt.problem_reader import load_problem
from mcr_opt.replay.chain import replay

from common import RESULTS, write_result



def make_problem(n: int, folder) -> "mcr_opt.problem.Problem":
    """The smooth bend on n links of 10 mm (module docstring), written as a problem file and read."""
    angles = [[0, 0, 0]] + [[0, round(180.0 / (n - 1), 6), 0] for _ in range(n - 1)]
    text = f"""name = "bend_{n}"
[robot]
n_links = {n}
link_length_mm = 10
diameter_mm = 2.0
core_diameter_mm = 1.0
magnetization_kA_per_m = 100
moduli_kPa = [500, 500, 10000]
[path]
joint_angles_deg = {angles}
[insertion]
increment_mm = 1
[solver]
seed = 0
"""
    path = Path(folder) / f"bend_{n}.toml"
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


def measure(problem, row: dict) -> None:
    """One size, into ``row`` as it goes: the builds, one start of ``insertion``, the replay
    (see the module docstring). A step that fails leaves what was measured before it."""
    built = nlp_cache.STATS["built"]
    _, row["stage1_build_s"] = timed(lambda: ResidualNLP(problem, STAGE1_MARGIN, max_iter=STAGE1_MAX_ITER))
    assert nlp_cache.STATS["built"] == built + 1, "stage 1 was not built (the cache was not empty)"
    loaded = nlp_cache.STATS["loaded"]
    _, row["stage1_load_s"] = timed(lambda: ResidualNLP(problem, STAGE1_MARGIN, max_iter=STAGE1_MAX_ITER))
    form, row["formulation_warm_s"] = timed(lambda: formulation_for(problem))
    assert nlp_cache.STATS["loaded"] == loaded + 2, "stage 1 was not loaded from the cache"
    n_total = problem.robot.n_links * problem.segments_per_link
    _, row["eigen_function_s"] = timed(lambda: eigen_directional(n_total))
    sample = qmc.LatinHypercube(d=form.sample_dim, seed=problem.seed).random(1)[0]  # start_samples' first
    _, row["stage1_solve_s"] = timed(lambda: form.stage1_theta(form.start(sample)))  # stage 1 alone, once more
    result, row["solve_one_start_s"] = timed(lambda: form.solve(form.start(sample)))
    row.update(iterations=result.iterations, status=result.status, converged=result.converged,
               stage2_per_iteration_s=(row["solve_one_start_s"] - row["stage1_solve_s"]) / max(result.iterations, 1),
               load_1min=os.getloadavg()[0])
    chain, path = chain_design(problem, result.directions), path_points_world(problem)
    rep, row["replay_s"] = timed(lambda: replay(chain, result.schedule, 10, path))
    row.update(replay_rows=len(result.schedule), replay_mean_error_mm=rep.mean_spatial_error_mm,
               stable_throughout=rep.stable_throughout)


def replay_stage1(problem, row: dict) -> None:
    """The replay timed on stage 1's design (its first start), when stage 2 cannot be had."""
    nlp = ResidualNLP(problem, STAGE1_MARGIN, max_iter=STAGE1_MAX_ITER)  # loaded from the cache
    sample = qmc.LatinHypercube(d=nlp.sample_dim, seed=problem.seed).random(1)[0]
    (p, b, *_), row["stage1_solve_s"] = timed(lambda: nlp.solve(nlp.start(sample)))
    schedule = nlp.fields.schedule(b)
    chain, path = chain_design(problem, nlp.profile.directions_array(p)), path_points_world(problem)
    rep, row["replay_s"] = timed(lambda: replay(chain, schedule, 10, path))
    row.update(replay_of="stage 1 design", replay_rows=len(schedule), replay_mean_error_mm=rep.mean_spatial_error_mm,
               stable_throughout=rep.stable_throughout)


def sizes(problem) -> dict:
    """The insertion NLP's dimensions: design variables and model outputs (nominal)."""
    from mcr_opt.design.fields import field_parametrization_for
    from mcr_opt.design.insertion_model import InsertionModel
    from mcr_opt.design.magnetization import profile_for

    m = InsertionModel(problem, profile_for(problem), field_parametrization_for(problem))
    return {"n_theta": m.n_theta, "model_outputs": m.n_res + m.rows + m.n_jump}


def show(row) -> str:
    def f(key, fmt=".3f"):
        return "-" if key not in row else format(row[key], fmt)

    text = (f"N={row['n_links']:3d}: stage 1 build {f('stage1_build_s')} s (load {f('stage1_load_s')} s), "
            f"rest of the formulation {f('formulation_warm_s')} s, eigen Function {f('eigen_function_s')} s; "
            f"one start {f('solve_one_start_s', '.2f')} s (stage 1 {f('stage1_solve_s', '.2f')} s; "
            f"{row.get('iterations', '-')} iterations, {f('stage2_per_iteration_s', '.2f')} s each, "
            f"{row.get('status', '-')}); replay {f('replay_s')} s ({row.get('replay_rows', '-')} rows, "
            f"{f('replay_mean_error_mm', '.2f')} mm)")
    return text + (f"; FAILED: {row['error']}" if "error" in row else "")


def exponent(ns, ts) -> float | None:
    ns, ts = np.asarray(ns, float), np.asarray(ts, float)
    ok = np.isfinite(ts) & (ts > 0)
    if ok.sum() < 2:
        return None
    return float(np.polyfit(np.log(ns[ok]), np.log(ts[ok]), 1)[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--links", type=int, nargs="+", default=[5, 10, 20])
    ap.add_argument("--max-evaluations", nargs="+", default=[], metavar="[N:]E",
                    help="IPOPT iterations of stage 2: E for every size, N:E for N links only "
                         "(default: the formulation's own, 30)")
    ap.add_argument("--keep", action="store_true",
                    help="keep the rows of benchmarks/results/scaling.json for sizes not run now")
    args = ap.parse_args()
    budget = {}
    for item in args.max_evaluations:
        n, _, e = item.rpartition(":")
        budget[int(n) if n else None] = int(e)
    load = os.getloadavg()
    kept = []
    if args.keep and (RESULTS / "scaling.json").exists():
        kept = [r for r in json.loads((RESULTS / "scaling.json").read_text())["rows"] if r["n_links"] not in args.links]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["MCR_OPT_CACHE"] = str(Path(tmp) / "cache")  # empty: every build is cold
        for n in args.links:
            problem = design_problem(make_problem(n, tmp), budget.get(n, budget.get(None)))
            row = {"n_links": n, "link_length_mm": 10.0, "increment_mm": 1.0,
                   "max_evaluations": problem.max_evaluations, **sizes(problem)}
            rows.append(row)
            try:
                measure(problem, row)
            except (RuntimeError, MemoryError) as exc:  # e.g. CasADi's std::bad_alloc building an NLP
                row["error"] = str(exc).strip().splitlines()[-1][:300]
                if "replay_s" not in row and "stage1_build_s" in row:
                    replay_stage1(problem, row)  # the replay still gets timed, on stage 1's design
            print(show(row), flush=True)
            save(sorted(kept + rows, key=lambda r: r["n_links"]), load)  # after every size: a long run can stop


def save(rows, load) -> None:
    ns = [r["n_links"] for r in rows]
    keys = ("stage1_build_s", "stage1_load_s", "formulation_warm_s", "stage1_solve_s", "solve_one_start_s",
            "stage2_per_iteration_s", "replay_s")
    fits = {key: exponent(ns, [r.get(key, np.nan) for r in rows]) for key in keys}
    print("growth exponents (time ~ N^p, log-log least squares; goal p <= 3): "
          + ", ".join(f"{k} {v:.2f}" for k, v in fits.items() if v is not None))
    write_result("scaling", {"formulation": "insertion", "field": "steps", "robust": None, "starts": 1,
                             "rows": rows, "exponents": fits, "goal_exponent": 3}, load)


if __name__ == "__main__":
    main()
