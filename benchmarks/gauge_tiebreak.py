"""Does the planar rotation gauge's tie-break (mcr_opt/design/insertion.py, GAUGE_WEIGHT)
still help? The ducts solved with it at its shipped weight and at 0, nominal and robust
(8 seeded starts, the problem files as shipped otherwise), through the multistart itself
(its worker processes are forked, so they see the weight set here).

    python benchmarks/gauge_tiebreak.py [--problems bile_duct pancreatic_duct] [--weights 0.1 0]

Writes benchmarks/results/gauge_tiebreak.json (per problem, weight and kind: starts
converged, the chosen start, its nominal error and robust objective, its smallest row
eigenvalue, wall time) and prints a table.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import write_result  # noqa: E402

from mcr_opt.design import insertion, multistart  # noqa: E402
from mcr_opt.design.formulations import settle  # noqa: E402
from mcr_opt.problem_reader import load_problem  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--problems", nargs="*", default=["bile_duct", "pancreatic_duct"])
    ap.add_argument("--weights", nargs="*", type=float, default=[insertion.GAUGE_WEIGHT, 0.0])
    args = ap.parse_args()
    load = os.getloadavg()
    shipped = insertion.GAUGE_WEIGHT
    rows = []
    print("| problem | kind | gauge weight | converged | chosen | error [mm] | robust objective [mm] | min eigenvalue | wall [s] |\n"
          "| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for name in args.problems:
        for kind in ("nominal", "robust"):
            for weight in args.weights:
                insertion.GAUGE_WEIGHT = weight  # read when the NLP is built (a fresh formulation per run)
                multistart._CACHE.clear()
                problem = settle(load_problem(Path("problems") / f"{name}.toml"))
                if kind == "nominal":
                    problem = dataclasses.replace(problem, robust=None)
                best, results, wall = multistart.multistart(problem, progress=False)
                r = {"problem": name, "kind": kind, "gauge_weight": weight,
                     "converged": sum(s.design.converged for s in results), "chosen": best.index,
                     "mean_error_mm": best.replay.mean_spatial_error_mm, "robust_objective_mm": best.objective_value,
                     "min_eigenvalue": min(f.min_hessian_eig for f in best.replay.frames), "wall_s": wall}
                rows.append(r)
                print(f"| {name} | {kind} | {weight:g} | {r['converged']}/{len(results)} | {best.index} | "
                      f"{r['mean_error_mm']:.3f} | {r['robust_objective_mm']:.3f} | {r['min_eigenvalue']:.2f} | {wall:.0f} |",
                      flush=True)
    insertion.GAUGE_WEIGHT = shipped
    write_result("gauge_tiebreak", {"runs": rows}, load)


if __name__ == "__main__":
    main()
