"""Paths the toolkit was not tuned on (problems/unseen/): S-curves with an inflection,
spatial bends, 4 to 7 links. Each is solved by the real ``mcr-opt solve`` at default
settings (no ``[robust]`` table: the files declare none, so each is designed against the
default rig-error table), replayed by ``mcr-opt simulate``, and scored by

- the Fig. 8 metric (mean distance of the link ends from the path at each whole-link
  insertion, averaged over the design steps), and its worst design step;
- the every-row follow-the-leader error: at *every* 1 mm row, the points one link length
  apart back from the tip against the path at the same arc length, averaged over the
  points and then over the rows (what the body does between design steps);
- stability throughout, and the solve time;
- off-nominal: the worst of the declared single rig-error scenarios (the default table:
  0.5 mT stray field, 5 % gain, 2 deg misalignment, 10 % stiffness, advance first), from
  the solve's own replay of each (``design.robustness``), and whether every one is stable.

    python benchmarks/unseen_paths.py [--problems s_curve_5 ...] [--out OUT] [-- EXTRA SOLVE FLAGS]

Writes benchmarks/results/unseen_paths.json and prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import write_result  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
UNSEEN = ROOT / "problems" / "unseen"


def every_row_error_mm(simulation: dict, link_points_m, link_length_m: float) -> tuple[float, float]:
    """(mean over rows, worst row) of the follow-the-leader error [mm] (module docstring)."""
    from mcr_opt.model import polyline_point

    path = np.asarray(link_points_m)
    seg = link_length_m / simulation["segments_per_link"]
    per_row = []
    for frame in simulation["frames"]:
        pts = np.asarray(frame["points_m"])
        s = frame["insertion_m"]
        arcs = [s - j * link_length_m for j in range(int(np.floor(s / link_length_m + 1e-9)) + 1)]
        arcs = [a for a in arcs if a > 1e-12]
        d = [np.linalg.norm(pts[int(round(a / seg))] - polyline_point(path, link_length_m, a)) for a in arcs]
        per_row.append(1e3 * float(np.mean(d)))
    return float(np.mean(per_row)), float(np.max(per_row))


def run(name: str, out: Path, extra: list[str]) -> dict:
    problem = UNSEEN / f"{name}.toml"
    folder = out / name
    command = [sys.executable, "-m", "mcr_opt", "solve", str(problem), "-o", str(folder),
               "--no-progress", "--no-figures", *extra]
    t0 = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    solve_s = time.perf_counter() - t0
    solution = json.loads((folder / "solution.json").read_text())
    sim_path = folder / "simulation.json"
    subprocess.run([sys.executable, "-m", "mcr_opt", "simulate", str(folder / "solution.json"), "-o", str(sim_path)],
                   check=True, stdout=subprocess.DEVNULL)
    simulation = json.loads(sim_path.read_text())
    mean_row, worst_row = every_row_error_mm(simulation, solution["path"]["link_points_m"],
                                             solution["robot"]["link_length_m"])
    steps = simulation["metrics"]["step_mean_error_mm"]
    return {"problem": name, "command": " ".join(["mcr-opt", "solve", f"problems/unseen/{name}.toml", *extra]),
            "n_links": solution["robot"]["n_links"],
            "fig8_mean_mm": simulation["metrics"]["mean_spatial_error_mm"],
            "worst_step_mm": max(steps), "worst_step": int(np.argmax(steps)) + 1,
            "every_row_mean_mm": mean_row, "every_row_worst_mm": worst_row,
            "stable": all(f["stable"] for f in simulation["frames"]),
            "max_twist_deg": simulation["metrics"]["max_twist_deg"],
            "starts_converged": f'{solution["metrics"].get("starts_converged")}/{solution["metrics"].get("starts")}',
            "starts_dropped": solution["metrics"].get("starts_dropped"),
            "designed_against": "nominal" if solution["design"]["robust"] is None else "rig errors",
            "worst_rig_error_mm": solution["design"]["robustness"]["worst_scenario_mm"],
            "worst_rig_error": solution["design"]["robustness"]["worst_scenario"],
            "stable_in_all_scenarios": solution["design"]["robustness"]["stable_in_all_scenarios"],
            "solve_s": solve_s}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", nargs="*", default=sorted(p.stem for p in UNSEEN.glob("*.toml")))
    ap.add_argument("--out", default="out/unseen")
    ap.add_argument("extra", nargs="*", help="flags passed on to mcr-opt solve (after --)")
    args = ap.parse_args()
    load = os.getloadavg()
    rows = []
    for name in args.problems:
        rows.append(run(name, Path(args.out), args.extra))
        r = rows[-1]
        print(f"| {r['problem']} | {r['n_links']} | {r['fig8_mean_mm']:.2f} | {r['worst_step_mm']:.2f} (step {r['worst_step']}) "
              f"| {r['every_row_mean_mm']:.2f} / {r['every_row_worst_mm']:.2f} | {'yes' if r['stable'] else 'NO'} "
              f"| {r['worst_rig_error_mm']:.2f} ({r['worst_rig_error']}) | {'yes' if r['stable_in_all_scenarios'] else 'NO'} "
              f"| {r['starts_converged']} | {r['solve_s']:.0f} |", flush=True)
    write_result("unseen_paths" + ("_" + "_".join(a.strip("-") for a in args.extra) if args.extra else ""),
                 {"rows": rows}, load)


if __name__ == "__main__":
    main()
