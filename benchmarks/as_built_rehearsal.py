"""The build -> observe -> identify -> re-design -> run loop, rehearsed on seeded robots
as built (docs/as_built.md, "Rehearsal").

For each tolerance (each link's magnetization turned by DEG about a seeded axis normal to
it, its moment scaled within 1 +- SCALE) and each of ROBOTS seeded robots, on the
simulated rig (real pyserial on pseudo-terminals, the plant the robot as built, a
points-v1 tracker of NOISE mm):

1. the design as it is, open loop and closed loop (`mcr-opt run [--closed-loop]`);
2. one observe run (`mcr-opt run --observe`), then `mcr-opt identify` (timed): each
   link's direction error, its moment/stiffness ratio error, and whether the reported
   2-sigma intervals cover the truth;
3. `mcr-opt solve PROBLEM --as-built ASBUILT.toml` (robust, as a user runs it), then that
   design open loop and closed loop on the same robot.

With ``--observe-schedule CHAR.json --identify-only`` the observe run executes a
characterization (`mcr-opt characterize`) instead, and only the identification is scored.

Path errors are the Fig. 8 mean over the whole-link insertions of what the plant really
did. Writes benchmarks/results/as_built_rehearsal.json (per robot as it goes, so a run
cut short keeps what it measured).

    python benchmarks/as_built_rehearsal.py --solution out/bile_duct/solution.json \\
        --problem problems/bile_duct.toml [--robots 20] [--tolerance 3 0.05 --tolerance 5 0.10]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mcr_opt.cli import main
from mcr_opt.replay.chain import design_from_solution, path_errors
from mcr_opt.rig.instrument_sims import Plant, SimulatedRig
from mcr_opt.rig_conditions import RigCondition
from mcr_opt.solution import load_solution

from common import RESULTS, recorded_path, write_result

OBSERVE_HZ = 5.0  # an observe run corrects nothing: faster than the rig, slow enough for a loaded machine
CLOSED_HZ = 5.0  # the closed-loop tests' rate (a correction must fit in its half period)


def quiet(argv) -> int:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return main(argv)


def rig_run(solution: Path, truth_design, mode: str, tmp: Path, noise_mm: float, seed: int):
    """One run of ``solution`` on a plant that is ``truth_design``; mode: open | closed | observe.
    Returns (exit code, Fig. 8 mean error of the plant [mm], log path). A run that a loaded
    machine made fault (a row late by more than a period) is run once more; its exit code
    is kept in the results either way."""
    result = _rig_run(solution, truth_design, mode, tmp, noise_mm, seed)
    return result if result[0] == 0 else _rig_run(solution, truth_design, mode, tmp, noise_mm, seed)


def _rig_run(solution: Path, truth_design, mode: str, tmp: Path, noise_mm: float, seed: int):
    sol = load_solution(solution)
    plant = Plant(truth_design, np.eye(3) * 2.0, np.zeros(3), 200, RigCondition())
    rate = {"open": OBSERVE_HZ, "observe": OBSERVE_HZ, "closed": CLOSED_HZ}[mode]
    log = tmp / f"{mode}-{time.monotonic_ns()}.jsonl"
    with SimulatedRig(plant=plant, tracker_noise_mm=noise_mm, tracker_seed=seed) as sim:
        rig = tmp / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=rate, reply_timeout_s=1.0,
                                    tracker_keys={"answer_budget_s": 0.9 / rate, "max_missing_in_row": 50,
                                                  "max_missing_fraction": 1.0} if mode == "closed" else None))
        flag = {"open": [], "closed": ["--closed-loop"], "observe": ["--observe"]}[mode]
        code = quiet(["run", str(solution), "--rig", str(rig), "--log", str(log), *flag])
        sim.settle()
    _, mean = path_errors(plant.frames, truth_design, plant.S, sol.path_points_m)
    return code, float(mean), log


def identification_errors(asbuilt_path: Path, truth_moments, design_moments) -> dict:
    from mcr_opt.as_built.document import load_as_built

    found = load_as_built(asbuilt_path)
    est = found.magnetization_Am2
    cos = np.sum(est * truth_moments, axis=1) / np.linalg.norm(est, axis=1) / np.linalg.norm(truth_moments, axis=1)
    turned = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    ratio = np.linalg.norm(est, axis=1) / np.linalg.norm(truth_moments, axis=1) - 1.0
    # coverage per scalar parameter, in the identification's own parameters
    from mcr_opt.as_built.robot_model import AsBuiltModel
    from mcr_opt.replay.chain import ChainDesign

    model = AsBuiltModel(ChainDesign(0.01, np.ones((len(est), 3)), design_moments))
    truth = model.theta_of(truth_moments)
    theta = model.theta_of(est, found.stray_field_mT)
    sigma = np.sqrt(np.diag(found.covariance))
    n = 3 * len(est)
    covered = np.abs(theta[:n] - truth[:n]) <= 2.0 * sigma[:n]
    covered_stray = np.abs(found.stray_field_mT) <= 2.0 * found.stray_field_sigma_mT  # the plant has none
    return {"direction_error_deg": turned.tolist(), "ratio_error": ratio.tolist(),
            "covered_2sigma": int(covered.sum() + covered_stray.sum()), "parameters": int(n + 3),
            "interval_2sigma_width": (4.0 * sigma).tolist(), "fit_rms_mm": found.fit_rms_mm,
            "seconds": found.fit.get("seconds")}


def one_robot(args, tol_deg: float, tol_scale: float, seed: int, tmp: Path) -> dict:
    sol = load_solution(args.solution)
    design = design_from_solution(sol)[0]
    truth = RigCondition(magnetization_turn_rad=float(np.radians(tol_deg)), magnetization_scale=tol_scale,
                         magnetization_seed=seed).placed(design)[0]
    out = {"seed": seed}
    t0 = time.perf_counter()
    codes = {}
    if not args.identify_only:
        codes["as_designed_open"], out["as_designed_open_mm"], _ = rig_run(args.solution, truth, "open", tmp,
                                                                         args.noise_mm, seed)
        codes["as_designed_closed"], out["as_designed_closed_mm"], _ = rig_run(args.solution, truth, "closed", tmp,
                                                                             args.noise_mm, seed)
    observed = args.observe_schedule or args.solution  # the design itself, or a characterization
    codes["observe"], _, log = rig_run(observed, truth, "observe", tmp, args.noise_mm, seed)
    out["exit_codes"] = codes
    asbuilt = tmp / f"asbuilt-{seed}.toml"
    started = time.perf_counter()
    code = quiet(["identify", str(log), "--solution", str(args.solution), "-o", str(asbuilt),
                  "--noise-mm", f"{args.noise_mm:g}", "--tolerance-deg", f"{max(tol_deg, 1.0):g}",
                  "--tolerance-scale", f"{max(tol_scale, 0.02):g}"])
    out["identify_wall_s"] = time.perf_counter() - started
    if code != 0:
        out["identify_exit"] = code
        return out
    out["identified"] = identification_errors(asbuilt, truth.moments_body_Am2, design.moments_body_Am2)
    if args.identify_only:
        return out
    redesign = tmp / f"redesign-{seed}"
    started = time.perf_counter()
    argv = ["solve", str(args.problem), "--as-built", str(asbuilt), "-o", str(redesign), "--no-figures",
            "--no-progress"] + ([] if args.robust_redesign else ["--no-robust"])
    code = quiet(argv)
    out["redesign_wall_s"] = time.perf_counter() - started
    if code != 0:
        out["redesign_exit"] = code
        return out
    new = redesign / "solution.json"
    codes["redesigned_open"], out["redesigned_open_mm"], _ = rig_run(new, truth, "open", tmp, args.noise_mm, seed)
    codes["redesigned_closed"], out["redesigned_closed_mm"], _ = rig_run(new, truth, "closed", tmp,
                                                                       args.noise_mm, seed)
    out["wall_s"] = time.perf_counter() - t0
    return out


def summarize(robots: list) -> dict:
    done = [r for r in robots if "redesigned_closed_mm" in r]
    summary = {"robots": len(robots), "complete": len(done),
               "runs_not_completed": sum(code != 0 for r in robots for code in r.get("exit_codes", {}).values())}
    for key in ("as_designed_open_mm", "as_designed_closed_mm", "redesigned_open_mm", "redesigned_closed_mm",
                "identify_wall_s", "redesign_wall_s"):
        values = np.array([r[key] for r in robots if key in r])
        if len(values):
            summary[key] = {"mean": float(values.mean()), "median": float(np.median(values)),
                            "worst": float(values.max())}
    ident = [r["identified"] for r in robots if "identified" in r]
    if ident:
        dirs = np.concatenate([i["direction_error_deg"] for i in ident])
        ratios = np.abs(np.concatenate([i["ratio_error"] for i in ident]))
        summary["direction_error_deg"] = {"median": float(np.median(dirs)), "worst": float(dirs.max()),
                                          "within_2deg": float(np.mean(dirs <= 2.0))}
        summary["ratio_error"] = {"median": float(np.median(ratios)), "worst": float(ratios.max()),
                                  "within_5pct": float(np.mean(ratios <= 0.05))}
        summary["coverage_2sigma"] = float(sum(i["covered_2sigma"] for i in ident) / sum(i["parameters"] for i in ident))
        summary["median_2sigma_width"] = float(np.median(np.concatenate([i["interval_2sigma_width"] for i in ident])))
    better = [r["redesigned_open_mm"] < r["as_designed_open_mm"] for r in done]
    summary["redesigned_open_better_on"] = f"{sum(better)}/{len(better)}"
    return summary


def main_(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--solution", required=True, type=Path)
    p.add_argument("--problem", required=True, type=Path)
    p.add_argument("--robots", type=int, default=20)
    p.add_argument("--first-seed", type=int, default=1)
    p.add_argument("--tolerance", type=float, nargs=2, action="append", metavar=("DEG", "SCALE"))
    p.add_argument("--noise-mm", type=float, default=0.1)
    p.add_argument("--nominal-redesign", dest="robust_redesign", action="store_false",
                   help="re-design with --no-robust (faster; the default is robust, as a user runs it)")
    p.add_argument("--observe-schedule", type=Path, default=None, metavar="CHAR.json",
                   help="observe this schedule (mcr-opt characterize's) instead of the design's own")
    p.add_argument("--identify-only", action="store_true", help="only observe and identify (no runs, no re-design)")
    p.add_argument("--name", default="as_built_rehearsal")
    args = p.parse_args(argv)
    tolerances = args.tolerance or [[3.0, 0.05], [5.0, 0.10]]
    load = os.getloadavg()
    result = {"solution": recorded_path(args.solution), "problem": recorded_path(args.problem),
              "observed": recorded_path(args.observe_schedule or args.solution),
              "noise_mm": args.noise_mm, "robust_redesign": args.robust_redesign, "tolerances": {}}
    with tempfile.TemporaryDirectory() as folder:
        for deg, scale in tolerances:
            label = f"{deg:g} deg / {100 * scale:g} %"
            robots = []
            result["tolerances"][label] = {"robots": robots}
            for seed in range(args.first_seed, args.first_seed + args.robots):
                robots.append(one_robot(args, deg, scale, seed, Path(folder)))
                result["tolerances"][label]["summary"] = summarize(robots)
                (RESULTS / f"{args.name}.partial.json").write_text(json.dumps(result, indent=1) + "\n")
                r = robots[-1]
                print(f"{label} robot {seed}: as designed {r.get('as_designed_open_mm', float('nan')):.3f} open / "
                      f"{r.get('as_designed_closed_mm', float('nan')):.3f} closed; re-designed "
                      f"{r.get('redesigned_open_mm', float('nan')):.3f} open / "
                      f"{r.get('redesigned_closed_mm', float('nan')):.3f} closed; identify "
                      f"{r.get('identify_wall_s', float('nan')):.1f} s", flush=True)
    write_result(args.name, result, load)
    (RESULTS / f"{args.name}.partial.json").unlink(missing_ok=True)
    for label, block in result["tolerances"].items():
        print(label, json.dumps(block["summary"]))
    return 0


if __name__ == "__main__":
    sys.exit(main_())
