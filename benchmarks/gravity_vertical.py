"""The bile duct in a vertical phantom: the design made with gravity against the one made
without it, each replayed with gravity (docs/replay.md, "Gravity").

Solves (unless given) ``problems/bile_duct.toml`` and ``problems/bile_duct_vertical.toml``
(the same duct with an ``[environment]``: gravity in the bending plane, water), each with
``--no-robust`` by default (``--robust`` keeps the problems' [robust] tables, or says that
the given solutions were solved so, and names the results ``gravity_vertical_robust``), then runs
``mcr-opt simulate SOL -o SIM --environment problems/bile_duct_vertical.toml`` of each, and
of each without gravity (its own environment, or ``--environment none``), and
records every replay's mean and largest step error. It also times the replay call of the
vertical design with gravity on the structured (rank-5 kernel) and on the dense path, and
without gravity, in fresh interpreters (medians of ``--repeat``).

    python benchmarks/gravity_vertical.py [--plain SOL.json --vertical SOL.json] [--robust]
        [--repeat 7] [--out-dir DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from common import ROOT, recorded_path, write_result

VERTICAL = ROOT / "problems" / "bile_duct_vertical.toml"
PLAIN = ROOT / "problems" / "bile_duct.toml"

TIMER = r"""
import sys, time, numpy as np
from dataclasses import replace
from mcr_opt.solution import load_solution
from mcr_opt.replay.request import environment_file
from mcr_opt.replay.chain import design_from_solution, replay
sol = load_solution(sys.argv[1])
if sys.argv[2] == "gravity":
    sol = sol.with_environment(environment_file(sys.argv[3]))
d, sch, pts = design_from_solution(sol)
replay(d, sch, 10, pts)
t = time.perf_counter(); r = replay(d, sch, 10, pts); print(time.perf_counter() - t)
"""


def _run(cmd, env=None):
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    if done.returncode:
        raise SystemExit(f"{' '.join(map(str, cmd))} failed:\n{done.stderr}")
    return done.stdout


def solve(problem: Path, out: Path, robust: bool) -> Path:
    cmd = [sys.executable, "-m", "mcr_opt", "solve", str(problem), "-o", str(out), "--no-progress", "--no-figures"]
    if not robust:
        cmd.append("--no-robust")
    _run(cmd)
    return out / "solution.json"


def simulate(sol: Path, out: Path, environment) -> dict:
    """One ``mcr-opt simulate`` (``environment``: None, a TOML file, or "none")."""
    cmd = [sys.executable, "-m", "mcr_opt", "simulate", str(sol), "-o", str(out)]
    if environment is not None:
        cmd += ["--environment", str(environment)]
    _run(cmd)
    m = json.loads(out.read_text())["metrics"]
    return {"command": f"mcr-opt simulate {recorded_path(sol)} -o SIM.json"
                       + (f" --environment {environment if environment == 'none' else recorded_path(environment)}"
                          if environment else ""),
            "mean_spatial_error_mm": m["mean_spatial_error_mm"], "max_step_error_mm": max(m["step_mean_error_mm"]),
            "step_mean_error_mm": m["step_mean_error_mm"], "stable_throughout": m["stable_throughout"]}


def time_replay(sol: Path, gravity: bool, dense: bool, repeat: int) -> float:
    env = {**os.environ, **({"MCR_OPT_KERNEL": "off"} if dense else {})}
    times = [float(_run([sys.executable, "-c", TIMER, str(sol), "gravity" if gravity else "plain", str(VERTICAL)],
                        env).strip()) for _ in range(repeat)]
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plain", type=Path, help="solution of problems/bile_duct.toml (else solved here)")
    ap.add_argument("--vertical", type=Path, help="solution of problems/bile_duct_vertical.toml (else solved here)")
    ap.add_argument("--robust", action="store_true",
                    help="solve with the problems' [robust] tables (with given solutions: they were)")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--out-dir", type=Path, help="keep the solutions and simulations here")
    args = ap.parse_args()
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        work = (args.out_dir or Path(tmp)).resolve()
        work.mkdir(parents=True, exist_ok=True)
        plain = args.plain.resolve() if args.plain else solve(PLAIN, work / "plain", args.robust)
        vertical = args.vertical.resolve() if args.vertical else solve(VERTICAL, work / "vertical", args.robust)
        rows = {
            "designed without gravity, replayed without": simulate(plain, work / "plain_sim.json", None),
            "designed without gravity, replayed with": simulate(plain, work / "plain_vertical_sim.json", VERTICAL),
            "designed with gravity, replayed with": simulate(vertical, work / "vertical_sim.json", VERTICAL),
            "designed with gravity, replayed without": simulate(vertical, work / "vertical_plain_sim.json", "none"),
        }
        for label, row in rows.items():
            print(f"{label:42s} mean {row['mean_spatial_error_mm']:.3f} mm, max step {row['max_step_error_mm']:.3f} mm,"
                  f" stable {row['stable_throughout']}")
        timing = {"structured_gravity_s": time_replay(vertical, True, False, args.repeat),
                  "structured_no_gravity_s": time_replay(vertical, False, False, args.repeat),
                  "dense_gravity_s": time_replay(vertical, True, True, args.repeat),
                  "dense_no_gravity_s": time_replay(vertical, False, True, args.repeat)}
        print({k: round(v, 4) for k, v in timing.items()})
        write_result("gravity_vertical" + ("_robust" if args.robust else ""), {"robust": args.robust, "plain": recorded_path(plain),
                                          "vertical": recorded_path(vertical), "replays": rows,
                                          "replay_call_median": timing, "repeat": args.repeat}, load_before)


if __name__ == "__main__":
    main()
