"""Every-row follow-the-leader error of solved designs, replayed (docs/design.md).

For each solution of the problem, the replay (10 segments per link, the problem's rows)
and, at every row, the distance of each point one link length apart back from the tip
(and of every link end at a design step) to its place on the path polyline: the points
the `insertion` path cost weighs; here unweighted, mean and max over all rows [mm]. Also
the Fig. 8 mean error and the smallest Hessian eigenvalue over the rows (/ k_bar).

    python benchmarks/follow_the_leader.py PROBLEM.toml SOLUTION.json [SOLUTION.json ...]
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from mcr_opt.design.fields import field_parametrization_for
from mcr_opt.design.formulations import settle
from mcr_opt.design.insertion_model import InsertionModel
from mcr_opt.design.magnetization import profile_for
from mcr_opt.problem_reader import load_problem
from mcr_opt.replay.chain import design_from_solution, replay
from mcr_opt.solution import load_solution


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problem")
    ap.add_argument("solutions", nargs="+")
    args = ap.parse_args()
    pr = dataclasses.replace(settle(load_problem(args.problem)), robust=None)
    targets = InsertionModel(pr, profile_for(pr), field_parametrization_for(pr), w_between=1.0).targets
    for path in args.solutions:
        design, schedule, points = design_from_solution(load_solution(path))
        rep = replay(design, schedule, pr.segments_per_link, points)
        errors = np.array([1e3 * np.linalg.norm(frame.points_m[col] - world)
                           for frame, row in zip(rep.frames, targets) for col, world, _ in row])
        print(f"{path}: Fig. 8 mean {rep.mean_spatial_error_mm:.2f} mm; every row: mean {errors.mean():.2f}, "
              f"max {errors.max():.2f} mm; smallest eigenvalue {min(f.min_hessian_eig for f in rep.frames):.3f}")


if __name__ == "__main__":
    main()
