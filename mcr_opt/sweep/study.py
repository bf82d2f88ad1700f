"""The grid points as independent Dask tasks, and the rows they return."""

from __future__ import annotations

import threading
import time

import numpy as np

from ..problem import Problem
from .spec import SweepSpec, point_problem

# IPOPT with MUMPS is not thread-safe (casadi#3456): should a worker run several task
# threads after all (an external cluster started with --nthreads > 1), its solves queue
_SOLVE_LOCK = threading.Lock()

COLUMNS = ("ez_over_ex", "max_field_mT", "Ex_kPa", "Ez_kPa", "mean_spatial_error_mm", "worst_step_error_mm",
           "stable_throughout", "max_twist_deg", "starts", "starts_converged", "chosen_start",
           "solve_time_s", "formulation", "robust_design", "worst_declared_mm", "worst_declared_label",
           "monte_carlo_p95_mm", "max_twist_any_deg", "score_time_s")


def score_point(problem: Problem, best, score: dict) -> dict:
    """The chosen design under the declared rig errors (``score["robust"]``): its worst
    scenario, the Monte-Carlo p95 of ``score["monte_carlo"]`` draws, and the largest
    twist in any of those replays (one process: the cluster is the parallelism)."""
    from ..design.chain import chain_design
    from ..design.paths import path_points_world
    from ..robustness.evaluate import evaluate

    t0 = time.perf_counter()
    rb = evaluate(chain_design(problem, best.directions), best.schedule, path_points_world(problem), score["robust"],
                  draws=score["monte_carlo"], seed=score["seed"], segments_per_link=problem.segments_per_link,
                  workers=1)
    declared = [r for r, d in zip(rb.scenarios, rb.declared) if d]
    worst = max(declared, key=lambda r: (not r.stable, np.nan_to_num(r.mean_error_mm, nan=np.inf)))
    mc = rb.monte_carlo
    return {"worst_declared_mm": float(worst.mean_error_mm) if worst.stable else float("inf"),
            "worst_declared_label": worst.condition.label,
            "monte_carlo_p95_mm": float(mc["p95_mm"]) if mc else float("nan"),
            "max_twist_any_deg": float(max(r.max_twist_deg for r in rb.scenarios + rb.draws)),
            "score_time_s": time.perf_counter() - t0}


def solve_point(base: Problem, ez_over_ex: float, max_field_mT: float, ex_kPa: float | None = None,
                score: dict | None = None) -> dict:
    """One grid point: multistart on one process (the cluster provides the parallelism),
    then, with ``score``, the design judged under the declared rig errors."""
    import mcr_opt  # noqa: F401  (one BLAS thread in a freshly spawned worker)
    from ..design.multistart import multistart

    problem = point_problem(base, ez_over_ex, max_field_mT, ex_kPa)
    with _SOLVE_LOCK:
        t0 = time.perf_counter()
        best, results, _ = multistart(problem, progress=False)
        seconds = time.perf_counter() - t0
    r = best.replay
    steps = [float(e) for e in r.step_mean_error_mm]
    judged = dict.fromkeys(("worst_declared_mm", "monte_carlo_p95_mm", "max_twist_any_deg", "score_time_s"),
                           float("nan"))
    judged["worst_declared_label"] = ""
    if score is not None:
        judged.update(score_point(problem, best, score))
    return {
        "ez_over_ex": float(ez_over_ex), "max_field_mT": float(max_field_mT),
        "Ex_kPa": problem.robot.moduli_Pa[0] * 1e-3, "Ez_kPa": problem.robot.moduli_Pa[2] * 1e-3,
        "mean_spatial_error_mm": float(r.mean_spatial_error_mm),
        "worst_step_error_mm": max(steps) if steps else float("nan"),
        "stable_throughout": bool(r.stable_throughout),
        "max_twist_deg": float(r.max_twist_deg),
        "starts": len(results), "starts_converged": int(sum(x.converged for x in results)),
        "chosen_start": int(best.index), "solve_time_s": seconds, "formulation": problem.formulation,
        "robust_design": problem.robust is not None, **judged,
    }


def run_sweep(spec: SweepSpec, client, report=print) -> list[dict]:
    """Submit every point, report each as it finishes; rows in grid order."""
    from distributed import as_completed

    base = client.scatter(spec.problem, broadcast=True)  # sent once, not once per task
    points = spec.points()
    futures = {client.submit(solve_point, base, r, b, e, spec.score, pure=False, key=f"point-{i}"): i
               for i, (r, b, e) in enumerate(points)}
    rows: list[dict | None] = [None] * len(points)
    for done, fut in enumerate(as_completed(futures), start=1):
        row = fut.result()
        rows[futures[fut]] = row
        judged = (f", worst rig error {row['worst_declared_mm']:.2f} mm, p95 {row['monte_carlo_p95_mm']:.2f} mm"
                  if spec.score is not None else "")
        report(f"[{done}/{len(points)}] Ez/Ex {row['ez_over_ex']:g}, {row['max_field_mT']:g} mT, Ex "
               f"{row['Ex_kPa']:g} kPa: mean error {row['mean_spatial_error_mm']:.2f} mm, worst step "
               f"{row['worst_step_error_mm']:.2f} mm, stable {row['stable_throughout']}, twist "
               f"{row['max_twist_deg']:.1f} deg{judged} ({row['solve_time_s']:.1f} s)")
    return rows


def metric_grid(spec: SweepSpec, rows: list[dict], metric: str) -> np.ndarray:
    """(ratios, second axis) array of one metric (booleans as 0/1)."""
    second = spec.second_values
    grid = np.full((len(spec.ez_over_ex), len(second)), np.nan)
    key = "Ex_kPa" if spec.second_axis == "ex_kPa" else "max_field_mT"
    for row in rows:
        i = spec.ez_over_ex.index(row["ez_over_ex"])
        j = int(np.argmin([abs(v - row[key]) for v in second]))
        grid[i, j] = float(row[metric])
    return grid
