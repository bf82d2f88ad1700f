"""Design: IPOPT multistart against a genetic algorithm on the same residual objective.

The objective is the paper's Eq. 2 residual of ``problems/bile_duct.toml``
(formulation ``residual``, no stability margin): sum over the design steps of
|lambda_t / k_bar|^2, with the directions and one field per design step as variables.

- IPOPT: :class:`mcr_opt.design.residual.ResidualNLP`, started from the multistart's own
  Latin hypercube (the samples of ``start_samples``), solved one start after another,
  unit directions as equality constraints, fields in [-1, 1] x max field. Timed in two
  fresh processes on an empty NLP cache (``mcr_opt/design/nlp_cache.py``) of its own:
  first *cold* (the solver is built and written to the cache), then *warm* (the solver
  is loaded from it, as on every solve of this problem shape after the first). Each
  clock starts before ``ResidualNLP(problem)``, so the build or the load is counted.
  ``--ipopt-repeat`` such pairs (default 5); the run with the median time to its first
  start's end is the one reported.
- GA (pymoo 0.6): the same expression rebuilt here from ``mcr_opt.model_symbolic.chain_functions``
  (checked against IPOPT's objective at IPOPT's optimum), each direction parametrised by
  spherical angles so the GA is bounded but unconstrained, evaluated a whole population
  at a time through ``Function.map``. Settings as MATLAB ``ga``'s defaults where pymoo
  allows (see ``GA_SETTINGS`` and BENCHMARKS.md).

Reported: each one's best objective, the wall time each needs to reach the GA's final
objective, and their ratio (headline: IPOPT warm, the cached solver's load counted; also
cold, the build counted).

    python benchmarks/design_vs_ga.py [--seeds 0 1 2] [--starts 32] [--ipopt-repeat 5]
"""

from __future__ import annotations

import mcr_opt  # noqa: F401  first: one BLAS thread, set before numpy loads OpenBLAS
import argparse
import dataclasses
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from scipy.stats import qmc

from mcr_opt import model_symbolic
from mcr_opt.design import nlp_cache
from mcr_opt.design.fields import Steps
from mcr_opt.design.magnetization import profile_for
from mcr_opt.design.residual import ResidualNLP
from mcr_opt.problem_reader import load_problem

from common import write_result

ROOT = Path(__file__).resolve().parents[1]
PROBLEM = ROOT / "problems" / "bile_duct.toml"


def residual_problem(starts: int):
    # loaded as written, then switched: load_problem's formulation override trips over
    # the file's own [solver] formulation key (reported to the lead)
    return dataclasses.replace(load_problem(PROBLEM), formulation="residual", starts=starts, workers=1)


def residual_function(problem) -> ca.Function:
    """J(u, b): u (3N,) body directions, b (3T,) fields / max field; the ResidualNLP's f."""
    robot = problem.robot
    n = robot.n_links
    steps = problem.design_step_list
    u = ca.SX.sym("u", 3 * n)
    b = ca.SX.sym("b", 3 * len(steps))
    m_all = robot.link_moment_Am2 * u
    k_all = robot.joint_stiffness_table.reshape(-1)
    k_bar = robot.mean_bending_stiffness
    q_path = problem.path_joint_angles_rad
    J = 0
    for idx, t in enumerate(steps):
        B_base = ca.mtimes(problem.base_rotation.T, problem.max_field_T * b[3 * idx:3 * idx + 3])
        lam = model_symbolic.chain_functions(t)["residual"](q_path[:t].reshape(-1), m_all[3 * (n - t):],
                                                   k_all[3 * (n - t):], B_base) / k_bar
        J += ca.sumsqr(lam)
    return ca.Function("J", [u, b], [J], ["u", "b"], ["J"])


def spherical_function(problem, J: ca.Function) -> ca.Function:
    """J(z) for the GA: z = (theta_i, phi_i per link, then the fields / max field)."""
    n, nb = problem.robot.n_links, 3 * len(problem.design_step_list)
    z = ca.SX.sym("z", 2 * n + nb)
    th, ph = z[0:2 * n:2], z[1:2 * n:2]
    u = ca.vertcat(*[ca.vertcat(ca.sin(th[i]) * ca.cos(ph[i]), ca.sin(th[i]) * ca.sin(ph[i]), ca.cos(th[i]))
                     for i in range(n)])
    return ca.Function("J_sph", [z], [J(u, z[2 * n:])])


# ----------------------------------------------------------------------------- IPOPT
def samples(problem) -> np.ndarray:
    """The multistart's starts (``start_samples``' Latin hypercube), without building anything."""
    dim = profile_for(problem).sample_dim + Steps(problem).sample_dim
    return qmc.LatinHypercube(d=dim, seed=problem.seed).random(problem.starts)


def run_ipopt(problem):
    """IPOPT in this process: the NLP made (built or loaded, as the cache has it), then every start."""
    starts = samples(problem)
    built, loaded = nlp_cache.STATS["built"], nlp_cache.STATS["loaded"]
    t0 = time.perf_counter()
    nlp = ResidualNLP(problem)  # built or loaded once; its time counts
    make = time.perf_counter() - t0
    how = "built" if nlp_cache.STATS["built"] > built else "loaded" if nlp_cache.STATS["loaded"] > loaded else "?"
    assert nlp.sample_dim == starts.shape[1]
    trace = []  # (seconds since t0, objective, success)
    best = None
    for s in starts:
        p, b, f, ok, *_ = nlp.solve(nlp.start(s))
        trace.append((time.perf_counter() - t0, f, ok))
        if ok and (best is None or f < best["objective"]):
            best = {"objective": f, "directions": nlp.profile.directions_array(p).reshape(-1).tolist(),
                    "b": np.asarray(b).tolist()}
    return {"nlp": how, "nlp_s": make, "starts": len(trace), "converged": sum(ok for _, _, ok in trace),
            "best": best["objective"], "best_design": best, "total_s": trace[-1][0],
            "trace": [{"s": t, "objective": f, "success": ok} for t, f, ok in trace]}


def ipopt_in_fresh_process(starts: int, cache: str) -> dict:
    """``run_ipopt`` in a new interpreter with MCR_OPT_CACHE=cache (imports not timed)."""
    env = {**os.environ, "MCR_OPT_CACHE": cache}
    out = subprocess.run([sys.executable, __file__, "--ipopt-only", "--starts", str(starts)], env=env,
                         check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


# ----------------------------------------------------------------------------- GA
GA_SETTINGS = {
    "population": "50 if n_vars <= 5 else 200 (MATLAB PopulationSize default)",
    "elite": "ceil(0.05 * population) best parents survive unchanged (EliteCount)",
    "crossover": "uniform (= MATLAB crossoverscattered), applied to a pair with probability 0.8 (CrossoverFraction)",
    "mutation": "pymoo polynomial mutation, bounded (MATLAB mutationadaptfeasible is not in pymoo)",
    "selection": "binary tournament (MATLAB selectionstochunif with rank scaling is not in pymoo)",
    "replacement": "generational: the elite plus population - elite children (MATLAB's scheme)",
    "stop": "MATLAB's stall test (mean relative change |df|/(|f|+1) of the best value over "
            "50 generations <= 1e-6) or 100 * n_vars generations",
}


def matlab_stall(best: list[float], window: int = 50, tol: float = 1e-6) -> bool:
    """MATLAB ga's stall test (R2014a on): mean relative change of the best over ``window``."""
    if len(best) <= window:
        return False
    f = best[-window - 1:]
    change = sum(abs(f[i + 1] - f[i]) / (abs(f[i]) + 1) for i in range(window))
    return change / window <= tol


def run_ga(problem, J_sph: ca.Function, seed: int):
    from pymoo.algorithms.soo.nonconvex.ga import GA
    from pymoo.core.problem import Problem as PymooProblem
    from pymoo.core.survival import Survival
    from pymoo.operators.crossover.ux import UX
    from pymoo.operators.mutation.pm import PM

    n_var = J_sph.size1_in(0)
    pop = 50 if n_var <= 5 else 200
    elite = int(math.ceil(0.05 * pop))
    max_gen = 100 * n_var
    n, nb = problem.robot.n_links, 3 * len(problem.design_step_list)
    xl = np.concatenate([np.tile([0.0, -np.pi], n), -np.ones(nb)])
    xu = np.concatenate([np.tile([np.pi, np.pi], n), np.ones(nb)])
    batch = {}

    def evaluate(X):
        f = batch.get(len(X))
        if f is None:
            f = batch[len(X)] = J_sph.map(len(X))
        return np.asarray(f(X.T)).reshape(-1)

    class Residual(PymooProblem):
        def __init__(self):
            super().__init__(n_var=n_var, n_obj=1, xl=xl, xu=xu)

        def _evaluate(self, X, out, *args, **kwargs):
            out["F"] = evaluate(X)[:, None]

    class EliteSurvival(Survival):
        """Keep the ``elite`` best parents and every child (pymoo's default keeps the best of both)."""

        def __init__(self):
            super().__init__(filter_infeasible=False)

        def _do(self, problem_, merged, n_survive=None, **kwargs):
            F = merged.get("F")[:, 0]
            if len(merged) <= n_survive:  # the initial population
                order = np.argsort(F)
                merged.set("rank", np.argsort(order))
                return merged[order]
            parents = np.arange(len(merged) - (n_survive - elite))  # merge() puts parents first
            keep = parents[np.argsort(F[parents])[:elite]]
            children = np.arange(len(parents), len(merged))
            chosen = np.concatenate([keep, children])
            chosen = chosen[np.argsort(F[chosen])]
            out = merged[chosen]
            out.set("rank", np.arange(len(out)))
            return out

    algo = GA(pop_size=pop, n_offsprings=pop - elite, crossover=UX(prob=0.8), mutation=PM(),
              survival=EliteSurvival(), eliminate_duplicates=False)
    prob = Residual()
    t0 = time.perf_counter()
    algo.setup(prob, termination=("n_gen", max_gen + 1), seed=seed, verbose=False)
    best_trace, times = [], []
    while algo.has_next():
        infill = algo.ask()
        algo.evaluator.eval(prob, infill)
        algo.tell(infills=infill)
        best_trace.append(float(algo.opt[0].F[0]))
        times.append(time.perf_counter() - t0)
        if len(best_trace) >= max_gen or matlab_stall(best_trace):
            break
    final = best_trace[-1]
    reach = next(t for t, f in zip(times, best_trace) if f <= final)
    return {"seed": seed, "best": final, "generations": len(best_trace), "evaluations": int(algo.evaluator.n_eval),
            "total_s": times[-1], "reach_final_s": reach, "stalled": len(best_trace) < max_gen,
            "population": pop, "elite": elite, "max_generations": max_gen, "n_vars": n_var}


def ipopt_time_to(trace, target):
    """Seconds (from before the NLP is made) until a converged start reached ``target``."""
    return next((t["s"] for t in trace if t["success"] and t["objective"] <= target * (1 + 1e-9)), None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="GA seeds (first is the headline)")
    ap.add_argument("--starts", type=int, default=32, help="IPOPT starts (the residual default)")
    ap.add_argument("--ipopt-repeat", type=int, default=5,
                    help="IPOPT runs, cold and warm, each in a fresh process (the median run is reported)")
    ap.add_argument("--ipopt-only", action="store_true", help=argparse.SUPPRESS)  # the timed child process
    args = ap.parse_args()
    problem = residual_problem(args.starts)
    if args.ipopt_only:
        print(json.dumps(run_ipopt(problem)))
        return
    load = os.getloadavg()
    colds, warms = [], []
    for _ in range(args.ipopt_repeat):  # pairs: an empty cache of its own, built, then loaded
        with tempfile.TemporaryDirectory() as cache:
            colds.append(ipopt_in_fresh_process(args.starts, cache))
            warms.append(ipopt_in_fresh_process(args.starts, cache))
    for cold, warm in zip(colds, warms):
        assert (cold["nlp"], warm["nlp"]) == ("built", "loaded"), (cold["nlp"], warm["nlp"])
        # the loaded solver gives the built one's answers, start by start, to the last bit
        assert [t["objective"] for t in warm["trace"]] == [t["objective"] for t in cold["trace"]]
    # the headline IPOPT runs: the ones with the median time to the end of the first start
    cold, warm = (sorted(runs, key=lambda r: r["trace"][0]["s"])[len(runs) // 2] for runs in (colds, warms))
    best = warm["best_design"]
    J = residual_function(problem)
    # same objective: our rebuild against IPOPT's own f at its optimum
    check = float(J(best["directions"], best["b"]))
    assert abs(check - best["objective"]) <= 1e-9 * max(1.0, best["objective"]), (check, best["objective"])
    J_sph = spherical_function(problem, J)

    out = {"problem": str(PROBLEM.relative_to(ROOT)), "ipopt_warm": warm, "ipopt_cold": cold,
           "ipopt_repeat": args.ipopt_repeat,
           "ipopt_first_start_s": {"cold": [r["trace"][0]["s"] for r in colds],
                                   "warm": [r["trace"][0]["s"] for r in warms]},
           "ipopt_nlp_s": {"cold": [r["nlp_s"] for r in colds], "warm": [r["nlp_s"] for r in warms]},
           "ga_settings": GA_SETTINGS, "ga": []}
    for name, r, runs in (("cold (NLP built)", cold, colds), ("warm (NLP loaded from the cache)", warm, warms)):
        print(f"IPOPT {name}, median of {len(runs)}: {r['starts']} starts in {r['total_s']:.3f} s (NLP {r['nlp']} "
              f"in {r['nlp_s']:.3f} s), {r['converged']} converged, best {r['best']:.6g}; first start done at "
              + ", ".join(f"{x['trace'][0]['s']:.3f}" for x in runs) + " s")
    for seed in args.seeds:
        ga = run_ga(problem, J_sph, seed)
        for tag, r in (("", warm), ("_cold", cold)):
            t_ip = ipopt_time_to(r["trace"], ga["best"])
            ga["ipopt_reach_s" + tag] = t_ip
            ga["speedup_reach" + tag] = ga["reach_final_s"] / t_ip if t_ip else None
            ga["speedup_total" + tag] = ga["total_s"] / t_ip if t_ip else None
        ga["ipopt_better_or_equal"] = warm["best"] <= ga["best"] * (1 + 1e-9)
        out["ga"].append(ga)
        t_ip = ga["ipopt_reach_s"]
        print(f"GA seed {seed}: best {ga['best']:.6g} after {ga['generations']} generations "
              f"({ga['evaluations']} evaluations, {'stalled' if ga['stalled'] else 'generation limit'}), "
              f"{ga['total_s']:.2f} s, reached its final value at {ga['reach_final_s']:.2f} s; "
              + (f"IPOPT (NLP loaded) reached it at {t_ip:.3f} s -> {ga['speedup_reach']:.0f}x "
                 f"({ga['speedup_total']:.0f}x on GA's total; NLP built: {ga['ipopt_reach_s_cold']:.3f} s, "
                 f"{ga['speedup_reach_cold']:.0f}x)"
                 if t_ip else "IPOPT never reached it")
              + f"; IPOPT best / GA best = {warm['best'] / ga['best']:.3g}", flush=True)
    write_result("design_vs_ga", out, load)


if __name__ == "__main__":
    main()
