"""Open against closed loop on the simulated rig (docs/closed_loop.md).

For each design and each rig error of the robust-design list (and two at once), runs the
real ``mcr-opt run`` (in this process, real pyserial on pseudo-terminals) against
``SimulatedRig`` whose plant is the quasi-static replay under that error, once open loop
and once with ``--closed-loop``; the error is the plant's (the Fig. 8 metric of docs/conventions.md: link ends
against the path at every whole-link insertion, mean over the five steps). Writes
benchmarks/results/closed_loop_table.json and docs/figures/closed_loop_<design>.png.

    python benchmarks/closed_loop_table.py --solutions out [--tag _x] [--rate-hz 10] [--designs pancreatic_duct bile_duct]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mcr_opt.cli import main
from mcr_opt.rig.instrument_sims import Plant, SimulatedRig
from mcr_opt.rig_conditions import RigCondition
from mcr_opt.replay.chain import ChainDesign, path_errors
from mcr_opt.solution import load_solution

from common import recorded_path

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = [
    RigCondition(label="nominal"),
    RigCondition(label="0.5 mT stray x", field_offset_T=(5e-4, 0, 0)),
    RigCondition(label="0.5 mT stray y", field_offset_T=(0, 5e-4, 0)),
    RigCondition(label="0.5 mT stray z", field_offset_T=(0, 0, 5e-4)),
    RigCondition(label="gain +5 %", gain=1.05),
    RigCondition(label="gain -5 %", gain=0.95),
    RigCondition(label="misaligned 2 deg about x", misalignment_rad=(float(np.radians(2.0)), 0.0)),
    RigCondition(label="stiffness +10 %", stiffness_scale=1.1),
    RigCondition(label="stiffness -10 %", stiffness_scale=0.9),
    RigCondition(label="0.5 mT y + 10 % stiffer", field_offset_T=(0, 5e-4, 0), stiffness_scale=1.1),
]


def one_run(solution: Path, condition: RigCondition, closed: bool, rate_hz: float, tmp: Path):
    sol = load_solution(solution)
    design = ChainDesign(sol.link_length_m, sol.joint_stiffness, sol.moments_body_Am2, sol.base_rotation,
                         sol.base_origin_m)
    plant = Plant(design, np.eye(3) * 2.0, np.zeros(3), 200, condition)
    with SimulatedRig(plant=plant, tracker_noise_mm=0.2, tracker_seed=0) as sim:
        rig = tmp / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=rate_hz, reply_timeout_s=1.0))
        log = tmp / f"run-{time.monotonic_ns()}.jsonl"
        with contextlib.redirect_stdout(io.StringIO()):
            code = main(["run", str(solution), "--rig", str(rig), "--log", str(log)]
                        + (["--closed-loop"] if closed else []))
        sim.settle()
    steps, mean = path_errors(plant.frames, design, plant.S, sol.path_points_m)
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    rows = [e for e in rows if e["event"] == "row"]
    compute = [e["closed_loop"]["compute_s"] for e in rows if "closed_loop" in e]
    status = [e["closed_loop"]["status"] for e in rows if "closed_loop" in e]
    late = sum("late" in s for s in status)
    open_rows = sum(s != "corrected" for s in status)
    return {"exit": code, "mean_mm": mean, "steps_mm": steps, "compute_s": compute, "late_rows": late,
            "open_loop_rows": open_rows,
            "frames": plant.frames, "path": sol.path_points_m, "design": design}


def figure(name, runs, out: Path):
    """Measured (plant) link-end shape at each whole-link insertion, open and closed loop,
    for the two-error case, over the path (x-z plane, and y)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    for ax, (label, run) in zip(axes, runs.items()):
        path = np.asarray(run["path"]) * 1e3
        ax.plot(path[:, 0], path[:, 2], "k--o", lw=1.5, label="path (link ends)")
        design = run["design"]
        S = 10
        by_step = {}
        for f in run["frames"]:
            t = f.insertion_m / design.link_length_m
            if abs(t - round(t)) < 1e-6 and round(t) >= 1:
                by_step[int(round(t))] = f
        for t, f in sorted(by_step.items()):
            p = f.points_m * 1e3
            ax.plot(p[:, 0], p[:, 2], "-", color=plt.cm.viridis(t / 5), lw=2, label=f"step {t} ({t * 10} mm)")
        ax.set_title(f"{name}: {label}\n0.5 mT stray y + 10 % stiffer: mean error {run['mean_mm']:.2f} mm")
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("z [mm]")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main_(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rate-hz", type=float, default=10.0)
    p.add_argument("--designs", nargs="+", default=["pancreatic_duct", "bile_duct"])
    p.add_argument("--solutions", default="out", help="folder with <design>/solution.json "
                   "(e.g. from `mcr-opt solve problems/<design>.toml -o out/<design>`)")
    p.add_argument("--tag", default="", help="suffix of the result and figure names (another set of designs)")
    args = p.parse_args(argv)
    results = {"rate_hz": args.rate_hz, "tracker_noise_mm": 0.2, "machine": platform.platform(),
               "python": sys.version.split()[0], "designs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.designs:
            solution = Path(args.solutions) / name / "solution.json"
            table = []
            for cond in SCENARIOS:
                row = {"scenario": cond.label}
                for closed in (False, True):
                    r = one_run(solution, cond, closed, args.rate_hz, Path(tmp))
                    key = "closed" if closed else "open"
                    row[key] = {k: r[k] for k in ("exit", "mean_mm", "steps_mm", "late_rows", "open_loop_rows")}
                    if closed:
                        row[key]["compute_median_ms"] = 1e3 * float(np.median(r["compute_s"]))
                        row[key]["compute_p99_ms"] = 1e3 * float(np.percentile(r["compute_s"], 99))
                    if cond.label.startswith("0.5 mT y +"):
                        row.setdefault("_runs", {})[f"{key} loop"] = r
                print(f"{name:16s} {cond.label:28s} open {row['open']['mean_mm']:6.2f} mm  "
                      f"closed {row['closed']['mean_mm']:6.2f} mm  (late rows {row['closed']['late_rows']}, open-loop rows "
                      f"{row['closed']['open_loop_rows']}, exit {row['closed']['exit']})",
                      flush=True)
                runs = row.pop("_runs", None)
                if runs:
                    figure(name, runs, ROOT / "docs" / "figures" / f"closed_loop_{name}{args.tag}.png")
                table.append(row)
            results["designs"][name] = table
    results["solutions"] = {n: recorded_path(Path(args.solutions) / n / "solution.json", "FOLDER") for n in args.designs}
    out = ROOT / "benchmarks" / "results" / f"closed_loop_table{args.tag}.json"
    out.write_text(json.dumps(results, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main_()
