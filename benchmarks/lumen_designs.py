"""Designs in a lumen: clearance, wall force and error of the shipped ducts and of the stenosis.

Solves (``--run``) and then reads, for each case, ``OUT/<case>/solution.json`` and
``OUT/<case>/robustness/robustness.json``:

- ``bile``, ``pancreatic``: problems/bile_duct.toml and pancreatic_duct.toml as shipped
  (their lumen measured only, ``designed = false``), and ``bile_designed``,
  ``pancreatic_designed``: the same with ``designed = true``;
- ``stenosis``: problems/bile_duct_stenosis.toml (the bile duct narrowed to 3 mm at 30 mm),
  designed for the lumen, and ``stenosis_unaware``: the same with ``designed = false``.

Each pair of variants is solved side by side, so that both see the same machine load (the
solve-time cost of the lumen constraints).

The commands (``--run``), each solve with ``--workers 1``, two at a time:

    mcr-opt solve PROBLEM.toml -o OUT/<case> --no-progress --workers 1
    mcr-opt robustness OUT/<case>/solution.json -o OUT/<case>/robustness --draws D --no-progress

and writes ``results/lumen_designs.json``. Timings are indicative: the machine is shared.

    python benchmarks/lumen_designs.py OUT [--run] [--draws 200]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from common import ROOT, recorded_path, write_result

# case: (problem file, [lumen] designed as shipped (None) or set to this)
CASES = {"bile": ("problems/bile_duct.toml", None),
         "bile_designed": ("problems/bile_duct.toml", True),
         "pancreatic": ("problems/pancreatic_duct.toml", None),
         "pancreatic_designed": ("problems/pancreatic_duct.toml", True),
         "stenosis": ("problems/bile_duct_stenosis.toml", None),
         "stenosis_unaware": ("problems/bile_duct_stenosis.toml", False)}
PAIRS = (("stenosis", "stenosis_unaware"), ("pancreatic", "pancreatic_designed"), ("bile", "bile_designed"))


def variant(case: str, folder: Path) -> Path:
    """The case's problem file, with ``[lumen] designed`` set as the case says."""
    rel, designed = CASES[case]
    if designed is None:
        return ROOT / rel
    text = (ROOT / rel).read_text().replace('centerline = "paths/', f'centerline = "{ROOT / "problems" / "paths"}/')
    text = re.sub(r"^designed = .*\n", "", text, flags=re.M)
    text = re.sub(r"^margin_mm = (.*)$", rf"margin_mm = \1\ndesigned = {str(designed).lower()}", text,
                  count=1, flags=re.M)
    path = folder / f"{case}.toml"
    path.write_text(text)
    return path


def run(out: Path, draws: int) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    folder = Path(tempfile.mkdtemp())
    for pair in PAIRS:
        procs = [subprocess.Popen([sys.executable, "-m", "mcr_opt", "solve", str(variant(c, folder)),
                                   "-o", str(out / c), "--no-progress", "--workers", "1"], env=env,
                                  stdout=subprocess.DEVNULL) for c in pair]
        if any(p.wait() != 0 for p in procs):
            raise SystemExit(f"a solve of {pair} failed")
    for c in CASES:
        subprocess.run([sys.executable, "-m", "mcr_opt", "robustness", str(out / c / "solution.json"), "-o",
                        str(out / c / "robustness"), "--draws", str(draws), "--no-progress", "--no-figures"],
                       check=True, env=env, stdout=subprocess.DEVNULL)


def summary(out: Path, case: str) -> dict:
    sol = json.loads((out / case / "solution.json").read_text())
    m = sol["metrics"]
    row = {"solution": recorded_path(out / case / "solution.json"), "lumen_radius_mm": sol["lumen"]["radius_mm"],
           "margin_mm": sol["lumen"]["margin_mm"], "designed_for_lumen": sol["lumen"]["designed"],
           **{k: m[k] for k in ("mean_spatial_error_mm", "step_mean_error_mm", "stable_throughout", "min_clearance_mm",
                                "min_clearance_at", "contact_free", "max_contact_force_mN", "solve_time_s")},
           "robust_worst_mm": (sol["design"].get("robust") or {}).get("worst_mm")}
    rb_path = out / case / "robustness" / "robustness.json"
    if rb_path.exists():
        rb = json.loads(rb_path.read_text())
        scen = rb["scenarios"]
        tight = min(scen, key=lambda s: s["min_clearance_mm"])
        mc = rb["monte_carlo"] or {}
        row["robustness"] = {
            "worst_scenario": rb["worst_scenario"],
            "smallest_clearance_scenario": {"label": tight["label"], "min_clearance_mm": tight["min_clearance_mm"],
                                            "max_contact_force_mN": tight["max_contact_force_mN"]},
            "contact_free_in_all_scenarios": all(s["min_clearance_mm"] >= 0 for s in scen),
            "largest_wall_force_mN": max(s["max_contact_force_mN"] for s in scen),
            "monte_carlo": {**{k: mc.get(k) for k in ("draws", "median_mm", "p95_mm", "worst_mm",
                                                      "min_clearance_median_mm", "min_clearance_p5_mm",
                                                      "min_clearance_worst_mm", "fraction_contact_free")},
                            "max_contact_force_worst_mN": max(mc.get("max_contact_force_mN") or [0.0])}}
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--run", action="store_true", help="solve and judge the cases first (else read OUT)")
    ap.add_argument("--draws", type=int, default=200)
    args = ap.parse_args()
    load = os.getloadavg()
    if args.run:
        run(args.out, args.draws)
    rows = {c: summary(args.out, c) for c in CASES}
    for c, r in rows.items():
        rb = r.get("robustness", {})
        mc = rb.get("monte_carlo", {})
        print(f"{c:17s} error {r['mean_spatial_error_mm']:.2f} mm, clearance {r['min_clearance_mm']:.2f} mm "
              f"(at {r['min_clearance_at']['robot_arc_mm']:.0f} mm along the robot, {r['min_clearance_at']['insertion_mm']:.0f} "
              f"mm in), wall {r['max_contact_force_mN']:.2f} mN, solve {r['solve_time_s']:.0f} s; scenarios: smallest "
              f"clearance {rb.get('smallest_clearance_scenario', {}).get('min_clearance_mm', float('nan')):.2f} mm, "
              f"draws: clearance p5 {mc.get('min_clearance_p5_mm') or float('nan'):.2f} mm, contact free "
              f"{100 * (mc.get('fraction_contact_free') or 0):.0f} %")
    ratio = {"stenosis": rows["stenosis"]["solve_time_s"] / rows["stenosis_unaware"]["solve_time_s"],
             "pancreatic": rows["pancreatic_designed"]["solve_time_s"] / rows["pancreatic"]["solve_time_s"]}
    print("solve time with the lumen constraints / without: "
          + ", ".join(f"{k} {v:.2f}" for k, v in ratio.items()))
    write_result("lumen_designs", {"cases": rows, "solve_time_ratio_lumen": ratio,
                                   "commands": __doc__.split("The commands")[1].split("and writes")[0].strip()}, load)


if __name__ == "__main__":
    main()
