"""Does IPOPT converge more starts with the curvature the Gauss-Newton Hessian drops?

The insertion NLP hands IPOPT the Gauss-Newton Hessian (the model's second derivative is
declared zero, mcr_opt/design/insertion.py). This benchmark gives IPOPT the model's second
derivatives instead, by forward differences of its exact (implicit-function) Jacobian,
one replay and Jacobian per design variable per Hessian, and solves the same stage-2 NLP
from the same stage-1 starts:

- ``gn``: the shipped Gauss-Newton Hessian;
- ``constraints``: Gauss-Newton for the path residuals plus the exact curvature of the
  stability and continuity constraints (what an active constraint's multiplier needs);
- ``full``: the exact Hessian of the Lagrangian (residuals' curvature too).

    python benchmarks/hessian_variants.py [--problem bile_duct] [--starts 0 2 4] [--max-iter 60]
                                          [--variants gn constraints full] [--name NAME]

Writes benchmarks/results/hessian_variants.json (``--name``; per variant and start: IPOPT's status,
iterations, objective, replayed error, smallest row eigenvalue, wall time) and prints a
table. The difference Hessian costs n_theta extra replays per iteration: this is a
measurement of the idea, not a formulation.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import write_result  # noqa: E402

import casadi as ca  # noqa: E402

from mcr_opt.design import insertion  # noqa: E402
from mcr_opt.design.formulations import formulation_for, settle  # noqa: E402
from mcr_opt.design.multistart import start_samples  # noqa: E402
from mcr_opt.problem_reader import load_problem  # noqa: E402

STEP = 1e-6  # forward-difference step in the design variables (the unit box); roots are solved to 1e-10


class _SecondDerivative(ca.Callback):
    """(theta, y, J) -> d vec(J) / d theta by forward differences of the exact Jacobian
    (zero in y), symmetrised; ``rows``: which outputs keep their curvature."""

    def __init__(self, name, nlp, rows):
        ca.Callback.__init__(self)
        self.nlp, self.rows = nlp, rows
        self.construct(name, {})

    def get_n_in(self):
        return 3

    def get_n_out(self):
        return 2

    def get_sparsity_in(self, i):
        n_out, n_t = self.nlp.n_out, self.nlp.model.n_theta
        return [ca.Sparsity.dense(n_t, 1), ca.Sparsity.dense(n_out, 1), ca.Sparsity.dense(n_out, n_t)][i]

    def get_sparsity_out(self, i):
        n_out, n_t = self.nlp.n_out, self.nlp.model.n_theta
        return ca.Sparsity.dense(n_out * n_t, n_t) if i == 0 else ca.Sparsity(n_out * n_t, n_out)

    def eval(self, arg):
        theta = np.array(arg[0]).reshape(-1)
        J0 = np.array(arg[2])
        n_out, n_t = J0.shape
        T = np.zeros((n_out, n_t, n_t))
        for i in range(n_t):
            t = theta.copy()
            t[i] += STEP
            T[:, :, i] = (self.nlp.jacobian(t) - J0) / STEP
        T[~self.rows] = 0.0
        T = 0.5 * (T + T.transpose(0, 2, 1))
        return [T.transpose(1, 0, 2).reshape(n_out * n_t, n_t), ca.DM(ca.Sparsity(n_out * n_t, n_out))]


def _with_curvature(variant: str):
    """Make insertion's Jacobian Callback differentiable (or restore Gauss-Newton)."""
    cls = insertion._JacobianFunction
    if not hasattr(cls, "_gn_get_jacobian"):
        cls._gn_get_jacobian, cls._gn_get_jac_sparsity = cls.get_jacobian, cls.get_jac_sparsity
    if variant == "gn":
        cls.get_jacobian, cls.get_jac_sparsity = cls._gn_get_jacobian, cls._gn_get_jac_sparsity
        return

    def get_jacobian(self, name, inames, onames, opts):
        m, nlp = self.nlp.model, self.nlp
        rows = np.ones(nlp.n_out, dtype=bool)
        if variant == "constraints":
            for s in range(len(nlp.conditions)):
                rows[s * nlp.block:s * nlp.block + m.n_res] = False
        self._second = _SecondDerivative(name, nlp, rows)
        return self._second

    def get_jac_sparsity(self, oind, iind, symmetric):
        n = self.nlp.n_out * self.nlp.model.n_theta
        return ca.Sparsity.dense(n, self.nlp.model.n_theta) if iind == 0 else ca.Sparsity(n, self.nlp.n_out)

    cls.get_jacobian, cls.get_jac_sparsity = get_jacobian, get_jac_sparsity


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--problem", default="bile_duct")
    ap.add_argument("--starts", nargs="*", type=int, default=[0, 1, 2])
    ap.add_argument("--max-iter", type=int, default=60)
    ap.add_argument("--variants", nargs="*", default=["gn", "constraints", "full"])
    ap.add_argument("--name", default="hessian_variants", help="results file name (benchmarks/results/NAME.json)")
    args = ap.parse_args()
    load = os.getloadavg()
    problem = settle(load_problem(Path("problems") / f"{args.problem}.toml"))
    problem = dataclasses.replace(problem, robust=None)
    form = formulation_for(problem)
    samples = start_samples(problem)
    starts = {i: form.stage1_theta(form.start(samples[i])) for i in args.starts}
    rows = []
    print("| variant | start | status | iterations | objective [mm^2] | error [mm] | min eigenvalue | wall [s] |\n"
          "| --- | --- | --- | --- | --- | --- | --- | --- |")
    for variant in args.variants:
        _with_curvature(variant)
        nlp = insertion.InsertionNLP(problem, form.fields, form.profile, form.conditions[:1], lumen=False,
                                     max_iter=args.max_iter)
        for i, theta0 in starts.items():
            t0 = time.perf_counter()
            theta, f, ok, iters, status = nlp.solve(theta0)
            wall = time.perf_counter() - t0
            ev = form.checker.evaluate(theta, 0)
            r = {"variant": variant, "start": i, "status": status, "converged": ok, "iterations": iters,
                 "objective_mm2": f, "mean_error_mm": ev.replay.mean_spatial_error_mm,
                 "min_eigenvalue": min(fr.min_hessian_eig for fr in ev.replay.frames), "wall_s": wall}
            rows.append(r)
            print(f"| {variant} | {i} | {status} | {iters} | {f:.3f} | {r['mean_error_mm']:.3f} | "
                  f"{r['min_eigenvalue']:.2f} | {wall:.1f} |", flush=True)
    _with_curvature("gn")
    write_result(args.name, {"problem": args.problem, "max_iter": args.max_iter, "runs": rows}, load)


if __name__ == "__main__":
    main()
