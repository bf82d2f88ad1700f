"""Closed-loop compute per row: median and 99th percentile of the estimator +
controller's time, on the 5-link pancreatic design (50 segments at full insertion), in
the real run loop at the rig's 2 Hz.

Runs ``mcr-opt run SOLUTION --rig ... --closed-loop`` in this process against the
simulated rig (pseudo-terminals, real pyserial) whose plant has the hardest declared
error (0.5 mT stray field along y and a 10 % stiffer robot), ``--repeats`` times, and
reads every row's ``closed_loop.compute_s`` from the run logs (time.perf_counter around
the controller's step, measurement parsing excluded). Goal: median <= 20 ms, 99th
percentile <= 50 ms on 2 cores. Writes benchmarks/results/closed_loop_timing.json.

    python benchmarks/closed_loop_timing.py --solution SOLUTION.json   (e.g. a pancreatic_duct solve)
                                            [--rate-hz 2] [--repeats 2]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np

from mcr_opt.cli import main
from mcr_opt.rig.instrument_sims import Plant, SimulatedRig
from mcr_opt.rig_conditions import RigCondition
from mcr_opt.replay.chain import ChainDesign, path_errors
from mcr_opt.solution import load_solution

from common import recorded_path

ROOT = Path(__file__).resolve().parents[1]


def run_once(solution: Path, rate_hz: float, tmp: Path, seed: int):
    sol = load_solution(solution)
    design = ChainDesign(sol.link_length_m, sol.joint_stiffness, sol.moments_body_Am2, sol.base_rotation,
                         sol.base_origin_m)
    plant = Plant(design, np.eye(3) * 2.0, np.zeros(3), 200,
                  RigCondition(field_offset_T=(0.0, 5e-4, 0.0), stiffness_scale=1.1))
    with SimulatedRig(plant=plant, tracker_noise_mm=0.2, tracker_seed=seed) as sim:
        rig = tmp / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=rate_hz, reply_timeout_s=1.0))
        log = tmp / f"run{seed}.jsonl"
        with contextlib.redirect_stdout(io.StringIO()):
            code = main(["run", str(solution), "--rig", str(rig), "--log", str(log), "--closed-loop"])
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    rows = [e for e in rows if e["event"] == "row"]
    return code, rows, path_errors(plant.frames, design, plant.S, sol.path_points_m)[1]


def main_(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--solution", required=True, help="a solution.json (e.g. of mcr-opt solve problems/pancreatic_duct.toml)")
    p.add_argument("--rate-hz", type=float, default=2.0)
    p.add_argument("--repeats", type=int, default=2)
    args = p.parse_args(argv)
    load0 = os.getloadavg()
    compute, late, errors, by_n = [], 0, [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.repeats):
            code, rows, err = run_once(Path(args.solution), args.rate_hz, Path(tmp), seed)
            assert code == 0, code
            errors.append(err)
            for e in rows:
                cl = e["closed_loop"]
                compute.append(cl["compute_s"])
                late += "late" in cl["status"]
                by_n.setdefault(len(e["measured_points_mm"] or []) // 10, []).append(cl["compute_s"])
    c = np.array(compute) * 1e3
    result = {
        "solution": recorded_path(args.solution, "FOLDER"), "rate_hz": args.rate_hz, "rows": len(c), "repeats": args.repeats,
        "median_ms": float(np.median(c)), "p99_ms": float(np.percentile(c, 99)), "max_ms": float(c.max()),
        "mean_ms": float(c.mean()), "late_rows": int(late),
        "median_ms_by_inserted_links": {str(k): float(np.median(v) * 1e3) for k, v in sorted(by_n.items())},
        "plant_mean_error_mm": errors, "goal": {"median_ms": 20, "p99_ms": 50},
        "machine": {"platform": platform.platform(), "python": sys.version.split()[0], "cores": os.cpu_count(),
                    "load_before": load0, "load_after": os.getloadavg()},
    }
    print(f"{len(c)} rows: compute median {result['median_ms']:.1f} ms, p99 {result['p99_ms']:.1f} ms, "
          f"max {result['max_ms']:.1f} ms, late rows {late}; plant error {np.round(errors, 2).tolist()} mm; "
          f"load {load0[0]:.2f} -> {result['machine']['load_after'][0]:.2f}")
    out = ROOT / "benchmarks" / "results" / "closed_loop_timing.json"
    out.write_text(json.dumps(result, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main_()
