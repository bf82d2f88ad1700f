"""The results tables (README, docs/results.md): every named problem under every formulation and field
parametrization, each solved by the real ``mcr-opt solve`` command, then judged by the
robustness report (the default rig errors, 200 seeded Monte-Carlo draws).

    python benchmarks/named_problems.py [--problems bile_duct ...] [--variants default rows ...]
                                        [--out OUT] [--draws 200]

Writes benchmarks/results/named_problems.json (one record per problem and variant: the
command, nominal replay error, worst step, stability, twist, solve time, worst scenario,
Monte-Carlo median / 95th percentile / worst) and prints the markdown table. Solve times
depend on the machine's load, which the record keeps.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import recorded_path, write_result  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS_FILE = ROOT / "benchmarks" / "results" / "named_problems.json"
PROBLEMS = ["bile_duct", "pancreatic_duct", "bile_duct_tip_driven", "bile_duct_unreinforced", "free_space_bend"]
# name -> extra flags for `mcr-opt solve` (the default: the problem file as shipped)
VARIANTS = {
    "default": [],
    "nominal": ["--no-robust"],
    "rows": ["--field", "rows", "--no-robust"],
    "least_squares": ["--formulation", "least_squares", "--no-robust"],
    "least_squares_rows": ["--formulation", "least_squares", "--field", "rows", "--no-robust"],
    "residual": ["--formulation", "residual"],
}


def run(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def record(problem: str, variant: str, out: Path, draws: int) -> dict:
    folder = out / f"{problem}_{variant}"
    cmd = ["mcr-opt", "solve", f"problems/{problem}.toml", "-o", str(folder), "--no-progress",
           *VARIANTS[variant]]
    run(cmd)
    sol = json.loads((folder / "solution.json").read_text())
    rb_folder = out / f"{problem}_{variant}_robustness"
    run(["mcr-opt", "robustness", str(folder / "solution.json"), "-o", str(rb_folder), "--draws", str(draws),
         "--no-progress", "--robust-from", "problems/bile_duct.toml", "--no-figures"])
    rb = json.loads((rb_folder / "robustness.json").read_text())
    m = sol["metrics"]
    steps = m["step_mean_error_mm"]
    scen = [s for s in rb["scenarios"] if s.get("declared", True)]
    worst = max(scen, key=lambda s: s["mean_spatial_error_mm"])
    mc = rb.get("monte_carlo") or {}
    shown = [*cmd[:4], recorded_path(folder), *cmd[5:]]  # the output folder as a placeholder
    return {"problem": problem, "variant": variant, "command": " ".join(shown),
            "formulation": sol["formulation"], "design": {k: v for k, v in sol.get("design", {}).items()
                                                           if k in ("solver", "field_parametrization")},
            "robust_design": bool(sol.get("design", {}).get("robust")),
            "mean_error_mm": m["mean_spatial_error_mm"], "step_mean_error_mm": steps,
            "worst_step": int(max(range(len(steps)), key=lambda i: steps[i]) + 1) if steps else None,
            "stable_throughout": m["stable_throughout"], "max_twist_deg": m["max_twist_deg"],
            "solve_time_s": m["solve_time_s"], "starts": m["starts"], "starts_converged": m["starts_converged"],
            "worst_scenario": worst["label"], "worst_scenario_mm": worst["mean_spatial_error_mm"],
            "stable_in_all_scenarios": all(s["stable_throughout"] for s in scen),
            "mc_median_mm": mc.get("median_mm"), "mc_p95_mm": mc.get("p95_mm"), "mc_worst_mm": mc.get("worst_mm"),
            "ramp_report": sol.get("ramp_report", {}).get("materials", [{}])[0].get("tip_bend_deg", [None])[-1]
            if "ramp_report" in sol else None}


def table(rows: list[dict]) -> str:
    head = ("| problem | variant | mean error [mm] | worst step [mm] | stable | twist [deg] | solve [s] "
            "| worst rig error [mm] | MC p95 [mm] |\n|" + " --- |" * 9)
    lines = [head]
    for r in rows:
        steps = r["step_mean_error_mm"]
        worst = f"{max(steps):.2f} (step {r['worst_step']})" if steps else ""
        lines.append(f"| {r['problem']} | {r['variant']} | {r['mean_error_mm']:.2f} | {worst} | "
                     f"{'yes' if r['stable_throughout'] else 'NO'} | {r['max_twist_deg']:.2f} | {r['solve_time_s']:.0f} | "
                     f"{r['worst_scenario_mm']:.2f} ({r['worst_scenario']}) | "
                     f"{'' if r['mc_p95_mm'] is None else format(r['mc_p95_mm'], '.2f')} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", nargs="+", default=PROBLEMS)
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--out", type=Path, default=Path("out/named_problems"))
    ap.add_argument("--draws", type=int, default=200)
    args = ap.parse_args()
    load = os.getloadavg()
    rows = []
    for problem in args.problems:
        for variant in args.variants:
            if variant == "nominal" and "[robust]" not in (ROOT / "problems" / f"{problem}.toml").read_text():
                continue  # the default is already nominal
            rows.append(record(problem, variant, args.out, args.draws))
            print(table(rows[-1:]).splitlines()[-1], flush=True)
    # rows of problems and variants not run this time are kept from the last run
    old = RESULTS_FILE.exists() and json.loads(RESULTS_FILE.read_text()).get("rows", [])
    done = {(r["problem"], r["variant"]) for r in rows}
    kept = [r for r in (old or []) if (r["problem"], r["variant"]) not in done]
    order = {(p, v): i for i, (p, v) in enumerate((p, v) for p in PROBLEMS for v in VARIANTS)}
    rows = sorted(rows + kept, key=lambda r: order.get((r["problem"], r["variant"]), len(order)))
    write_result("named_problems", {"rows": rows, "draws": args.draws}, load)
    print(table(rows))


if __name__ == "__main__":
    main()
