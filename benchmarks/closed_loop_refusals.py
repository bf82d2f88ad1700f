"""How often is a clean closed-loop run refused? (docs/closed_loop.md, "Frames judged against the robot")

Runs the real ``mcr-opt run --closed-loop`` on the simulated rig (real pyserial on
pseudo-terminals; the plant is the replay of the solution, no plant error) ``--runs``
times, each with another seed of the tracker's Gaussian noise (``--noise-mm`` per
coordinate), and counts the runs that did not complete and the frames refused (by the
geometry checks, or judged not the robot: frozen, mirrored, fold-back, curvature, trust
radius). Goal: no run and no frame refused at 0.2 mm. Also the largest distance of a
frame from the predicted shape and the largest bend measured (what the trust radius and
the curvature bound must leave room for), and the runs a loaded machine stopped with
late corrections (not a refusal: the missing-reading policy). Writes
benchmarks/results/closed_loop_refusals{--tag}.json.

    python benchmarks/closed_loop_refusals.py --solution out/pancreatic_duct/solution.json [--runs 20] [--rate-hz 5] [--tag _x]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from mcr_opt.cli import main
from mcr_opt.rig.instrument_sims import Plant, SimulatedRig
from mcr_opt.rig_conditions import RigCondition
from mcr_opt.replay.chain import ChainDesign
from mcr_opt.solution import load_solution

from common import recorded_path, write_result


def one_run(solution: Path, seed: int, noise_mm: float, rate_hz: float, tmp: Path) -> dict:
    sol = load_solution(solution)
    design = ChainDesign(sol.link_length_m, sol.joint_stiffness, sol.moments_body_Am2, sol.base_rotation,
                         sol.base_origin_m)
    plant = Plant(design, np.eye(3) * 2.0, np.zeros(3), 200, RigCondition())
    with SimulatedRig(plant=plant, tracker_noise_mm=noise_mm, tracker_seed=seed) as sim:
        rig = tmp / "rig.toml"
        # nearly a period for the tracker's answer: a loaded machine delays the simulated one
        rig.write_text(sim.rig_toml(rate_hz=rate_hz, reply_timeout_s=1.0,
                                    tracker_keys={"answer_budget_s": 0.9 / rate_hz}))
        log = tmp / f"run-{seed}-{time.monotonic_ns()}.jsonl"
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            code = main(["run", str(solution), "--rig", str(rig), "--log", str(log), "--closed-loop"])
        sim.settle()
    entries = [json.loads(line) for line in log.read_text().splitlines()]
    rows = [e for e in entries if e["event"] == "row"]
    status = [e["closed_loop"]["status"] for e in rows]
    refused = [s for s in status if "refused frame" in s or "implausible" in s]
    late = [s for s in status if "late" in s]
    end = entries[-1]
    return {"seed": seed, "exit": code, "outcome": end["outcome"], "reason": end["reason"],
            "rows_done": end["rows_done"], "rows": len(sol.schedule), "frames_refused": len(refused),
            "refusals": refused[:5], "late_rows": len(late),
            "stopped_by_frame_judge": "FrameRefused" in end["reason"],
            "max_predicted_distance_mm": max((e["closed_loop"].get("predicted_distance_mm") or 0.0) for e in rows),
            "max_turn_deg": max((e["closed_loop"].get("turn_deg") or 0.0) for e in rows)}


def main_(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--solution", required=True)
    p.add_argument("--runs", type=int, default=20)
    p.add_argument("--noise-mm", type=float, default=0.2)
    p.add_argument("--rate-hz", type=float, default=5.0)
    p.add_argument("--tag", default="", help="suffix of the results file (e.g. _10hz)")
    args = p.parse_args(argv)
    load = os.getloadavg()
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.runs):
            r = one_run(Path(args.solution), seed, args.noise_mm, args.rate_hz, Path(tmp))
            runs.append(r)
            print(f"seed {seed:2d}: exit {r['exit']} {r['outcome']:9s} rows {r['rows_done']}/{r['rows']} "
                  f"refused frames {r['frames_refused']} late {r['late_rows']} "
                  f"max distance {r['max_predicted_distance_mm']:.3f} mm max turn {r['max_turn_deg']:.1f} deg"
                  + (f"\n    {r['reason'][:160]}" if r["reason"] else ""), flush=True)
    def refused(r):  # stopped by a frame refused, at once or through the missing-reading policy
        return r["stopped_by_frame_judge"] or ("TrackerBlind" in r["reason"] and
                                               ("refused frame" in r["reason"] or "implausible" in r["reason"]))

    summary = {"runs": len(runs), "runs_not_completed": sum(r["outcome"] != "completed" for r in runs),
               "runs_refused": sum(refused(r) for r in runs),
               "runs_stopped_by_late_corrections": sum("TrackerBlind" in r["reason"] and "late:" in r["reason"]
                                                       for r in runs),
               "runs_stopped_by_frame_judge": sum(r["stopped_by_frame_judge"] for r in runs),
               "frames_refused": sum(r["frames_refused"] for r in runs),
               "late_rows": sum(r["late_rows"] for r in runs),
               "max_predicted_distance_mm": max(r["max_predicted_distance_mm"] for r in runs),
               "max_turn_deg": max(r["max_turn_deg"] for r in runs)}
    print(json.dumps(summary))
    write_result(f"closed_loop_refusals{args.tag}", {"solution": recorded_path(args.solution, "FOLDER"),
                                          "noise_mm": args.noise_mm, "rate_hz": args.rate_hz, "plant": "nominal",
                                          "summary": summary, "per_run": runs}, load)


if __name__ == "__main__":
    main_()
