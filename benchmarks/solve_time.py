"""Solve time: the whole ``mcr-opt solve`` process, as a user runs it, for the two ducts.

Each case is ``mcr-opt solve problems/<name>.toml -o OUT --no-figures --no-progress
--starts 8 --workers 2`` plus its flags (below), timed as a whole process (interpreter,
imports, the multistart, the replays, the report and the files). The NLP disk cache
(``mcr_opt/design/nlp_cache.py``) is a temporary folder of this run's own, empty at the
start: each case's first run builds the solvers (*cold*, reported apart), the ``--runs``
after it load them (*warm*, the median reported: every solve of a problem shape after its
first on a machine).

    cases   bile_duct        --field steps --no-robust   cold + 3 warm
            bile_duct        --field rows  --no-robust   cold + 3 warm
            bile_duct        (the file's [robust] table)  1 warm
            pancreatic_duct  --field steps --no-robust   cold + 3 warm
            pancreatic_duct  (the file's [robust] table)  1 warm

Goals: <= 30 s with ``steps`` and <= 60 s with ``rows`` (nominal), and
the robust solve <= 5x the nominal one.

    python benchmarks/solve_time.py [--problems bile_duct pancreatic_duct] [--runs 3]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import write_result  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
COMMON = ["--no-figures", "--no-progress", "--starts", "8", "--workers", "2"]
# name -> (extra flags, runs after the cold one: None = --runs, else this many)
CASES = {
    "steps": (["--field", "steps", "--no-robust"], None),
    "rows": (["--field", "rows", "--no-robust"], None),
    "robust": ([], 1),
}
PER_PROBLEM = {"bile_duct": ["steps", "rows", "robust"], "pancreatic_duct": ["steps", "robust"]}
GOALS_S = {"steps": 30.0, "rows": 60.0}
ROBUST_GOAL_RATIO = 5.0


def solve(problem: str, flags: list[str], out: Path, env: dict) -> dict:
    cmd = [sys.executable, "-m", "mcr_opt", "solve", f"problems/{problem}.toml", "-o", str(out), *COMMON, *flags]
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, env=env, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    m = json.loads((out / "solution.json").read_text())["metrics"]
    return {"wall_s": wall, "multistart_s": m["solve_time_s"], "mean_error_mm": m["mean_spatial_error_mm"],
            "stable_throughout": m["stable_throughout"], "load_1min": os.getloadavg()[0]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", nargs="+", default=list(PER_PROBLEM), choices=list(PER_PROBLEM))
    ap.add_argument("--runs", type=int, default=3, help="warm runs per nominal case (median)")
    args = ap.parse_args()
    load = os.getloadavg()
    tmp = Path(tempfile.mkdtemp(prefix="mcr-opt-solve-time-"))
    env = {**os.environ, "MCR_OPT_CACHE": str(tmp / "cache")}
    results = []
    try:
        for problem in args.problems:
            for case in PER_PROBLEM[problem]:
                flags, runs = CASES[case]
                runs = args.runs if runs is None else runs
                cmd = f"mcr-opt solve problems/{problem}.toml -o OUT {' '.join(COMMON + flags)}"
                rec = {"problem": problem, "case": case, "command": cmd, "cold": None, "warm": []}
                if case != "robust":  # the robust solve's nominal stage is the steps case's: warm already
                    rec["cold"] = solve(problem, flags, tmp / "out", env)
                    print(f"{problem} {case}: cold {rec['cold']['wall_s']:.1f} s", flush=True)
                for _ in range(runs):
                    rec["warm"].append(solve(problem, flags, tmp / "out", env))
                    r = rec["warm"][-1]
                    print(f"{problem} {case}: warm {r['wall_s']:.1f} s (multistart {r['multistart_s']:.1f} s, "
                          f"{r['mean_error_mm']:.2f} mm, {'stable' if r['stable_throughout'] else 'UNSTABLE'}, "
                          f"load {r['load_1min']:.2f})", flush=True)
                rec["median_s"] = statistics.median(r["wall_s"] for r in rec["warm"])
                results.append(rec)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    by = {(r["problem"], r["case"]): r for r in results}
    verdicts = []
    for (problem, case), r in by.items():
        if case in GOALS_S:
            r["goal_s"] = GOALS_S[case]
            r["met"] = r["median_s"] <= GOALS_S[case]
        elif case == "robust" and (problem, "steps") in by:
            r["ratio_to_nominal"] = r["median_s"] / by[(problem, "steps")]["median_s"]
            r["goal_ratio"] = ROBUST_GOAL_RATIO
            r["met"] = r["ratio_to_nominal"] <= ROBUST_GOAL_RATIO
        verdicts.append(f"{problem} {case}: {r['median_s']:.1f} s"
                        + (f" (cold {r['cold']['wall_s']:.1f} s)" if r["cold"] else "")
                        + (f", {r['ratio_to_nominal']:.2f}x nominal" if "ratio_to_nominal" in r else "")
                        + ("" if "met" not in r else ", goal met" if r["met"] else ", goal MISSED"))
    print("\n".join(verdicts))
    write_result("solve_time", {"cases": results, "goals_s": GOALS_S, "robust_goal_ratio": ROBUST_GOAL_RATIO},
                 load)


if __name__ == "__main__":
    main()
