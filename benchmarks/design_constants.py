"""What one of the insertion formulation's constants does (mcr_opt/design/insertion.py):
the ducts solved with it at each of the given values, nominal and robust (8 seeded starts,
the problem files as shipped otherwise), through the multistart itself (its worker
processes are forked, so they see the value set here). Used for the rotation gauge's
tie-break (``GAUGE_WEIGHT``) and the stability margin (``MARGIN_FRACTION``).

    python benchmarks/design_constants.py --constant GAUGE_WEIGHT --values 0.1 0
    python benchmarks/design_constants.py --constant MARGIN_FRACTION --values 0.1 0.2 0.3
        [--problems bile_duct pancreatic_duct]

Writes benchmarks/results/design_constants_CONSTANT.json (per problem, value and kind:
starts converged, the chosen start, its nominal error and robust objective, its smallest
row eigenvalue, wall time) and prints a table.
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
    ap.add_argument("--constant", required=True, choices=["GAUGE_WEIGHT", "MARGIN_FRACTION"])
    ap.add_argument("--values", nargs="+", type=float, required=True)
    args = ap.parse_args()
    load = os.getloadavg()
    shipped = getattr(insertion, args.constant)
    rows = []
    print(f"| problem | kind | {args.constant} | converged | chosen | error [mm] | robust objective [mm] | min eigenvalue | wall [s] |\n"
          "| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for name in args.problems:
        for kind in ("nominal", "robust"):
            for value in args.values:
                setattr(insertion, args.constant, value)  # read when the NLP is built (a fresh formulation per run)
                multistart._CACHE.clear()
                problem = settle(load_problem(Path("problems") / f"{name}.toml"))
                if kind == "nominal":
                    problem = dataclasses.replace(problem, robust=None)
                best, results, wall = multistart.multistart(problem, progress=False)
                r = {"problem": name, "kind": kind, "value": value,
                     "converged": sum(s.design.converged for s in results), "chosen": best.index,
                     "mean_error_mm": best.replay.mean_spatial_error_mm, "robust_objective_mm": best.objective_value,
                     "min_eigenvalue": min(f.min_hessian_eig for f in best.replay.frames), "wall_s": wall}
                rows.append(r)
                print(f"| {name} | {kind} | {value:g} | {r['converged']}/{len(results)} | {best.index} | "
                      f"{r['mean_error_mm']:.3f} | {r['robust_objective_mm']:.3f} | {r['min_eigenvalue']:.2f} | {wall:.0f} |",
                      flush=True)
    setattr(insertion, args.constant, shipped)
    write_result(f"design_constants_{args.constant}", {"constant": args.constant, "runs": rows}, load)


if __name__ == "__main__":
    main()
