"""The insertion point off: open against closed loop on the simulated rig (docs/closed_loop.md).

The real ``mcr-opt run`` (in this process, real pyserial on pseudo-terminals) against
``SimulatedRig`` whose plant enters 1 mm off along x and 3 deg off about y (the bending
plane of the shipped ducts), either sign, and once with the field and material errors
as well; the tracker reports in the nominal base frame with 0.2 mm noise (seed 0), the
runner is not told. Both at ``--rate-hz`` (default 2, the rig's: the re-plan runs beside
the loop and lands a row or two after it starts; at 2 Hz a loaded machine does not make
the tracker late). Writes benchmarks/results/base_pose_table.json.

    python benchmarks/base_pose_table.py --solutions out [--designs pancreatic_duct bile_duct] [--rate-hz 2]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np

from closed_loop_table import one_run
from mcr_opt.fileio import atomic_write_json
from mcr_opt.rig_conditions import RigCondition

ROOT = Path(__file__).resolve().parents[1]
DEG = float(np.radians(1.0))
SCENARIOS = [
    RigCondition(label="nominal"),
    RigCondition(label="insertion point +1 mm x, +3 deg about y", base_offset_m=(1e-3, 0, 0),
                 base_rotation_rad=(0, 3 * DEG, 0)),
    RigCondition(label="insertion point -1 mm x, -3 deg about y", base_offset_m=(-1e-3, 0, 0),
                 base_rotation_rad=(0, -3 * DEG, 0)),
    RigCondition(label="+1 mm x, +3 deg y, 1.5 mT stray y, 20 % stiffer", base_offset_m=(1e-3, 0, 0),
                 base_rotation_rad=(0, 3 * DEG, 0), field_offset_T=(0, 1.5e-3, 0), stiffness_scale=1.2),
]


def pose_summary(log: Path) -> dict:
    """The last row's base pose estimate and sigma, and the plans adopted, from a run log."""
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    cl = [e["closed_loop"] for e in rows if e.get("event") == "row" and "closed_loop" in e]
    last = cl[-1] if cl else {}
    keys = ("base_offset_estimate_mm", "base_rotation_estimate_deg", "base_offset_sigma_mm", "base_rotation_sigma_deg")
    return {**{k: last.get(k) for k in keys},
            "plans_adopted_at_rows": [c["replan_adopted_at_row"] for c in cl if "replan_adopted_at_row" in c],
            "replan_s": [c["replan_s"] for c in cl if "replan_s" in c]}


def main_(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rate-hz", type=float, default=2.0)
    p.add_argument("--designs", nargs="+", default=["pancreatic_duct", "bile_duct"])
    p.add_argument("--solutions", default="out", help="folder with <design>/solution.json")
    args = p.parse_args(argv)
    results = {"rate_hz": args.rate_hz, "tracker_noise_mm": 0.2,
               "machine": platform.platform(), "python": sys.version.split()[0], "designs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.designs:
            solution = Path(args.solutions) / name / "solution.json"
            table = []
            for cond in SCENARIOS:
                row = {"scenario": cond.label, "condition": cond.to_json()}
                for closed in (False, True):
                    r = one_run(solution, cond, closed, args.rate_hz, Path(tmp))
                    key = "closed" if closed else "open"
                    row[key] = {k: r[k] for k in ("exit", "mean_mm", "steps_mm", "late_rows", "open_loop_rows")}
                    if not np.isfinite(row[key]["mean_mm"]):  # the run stopped before a whole link
                        row[key]["mean_mm"] = None
                    if closed:
                        logs = sorted(Path(tmp).glob("run-*.jsonl"), key=lambda f: f.stat().st_mtime)
                        row[key].update(pose_summary(logs[-1]))
                        row[key]["compute_median_ms"] = 1e3 * float(np.median(r["compute_s"]))
                print(f"{name:16s} {cond.label:48s} open {row['open']['mean_mm']} mm "
                      f"(exit {row['open']['exit']})  closed "
                      f"{row['closed']['mean_mm']:.2f} mm (steps {np.round(row['closed']['steps_mm'], 2).tolist()}; "
                      f"pose {np.round(row['closed']['base_offset_estimate_mm'], 2).tolist()} mm "
                      f"{np.round(row['closed']['base_rotation_estimate_deg'], 2).tolist()} deg; late "
                      f"{row['closed']['late_rows']}, open-loop rows {row['closed']['open_loop_rows']})", flush=True)
                table.append(row)
            results["designs"][name] = table
    out = ROOT / "benchmarks" / "results" / "base_pose_table.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out, results)
    print(f"wrote {out}")


if __name__ == "__main__":
    main_()
