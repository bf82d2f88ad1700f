"""The closed loop with the camera in it, against the same loop with a points-v1 tracker
(docs/camera.md), and ``measure`` on the camera run's frames against the plant.

For each design, on the simulated rig (real ``mcr-opt run --closed-loop``, real pyserial on
pseudo-terminals) whose plant is the quasi-static replay under a 0.5 mT out-of-plane stray
field and a 10 % stiffer robot: once with an exact points-v1 tracker (no noise), once with
points-v1 at 0.2 mm noise (rig-sim's default), once with ``rig-sim --camera``'s camera
(frames rendered from the plant after every move, calibrated from rendered checkerboards,
tracked by the ``camera`` tracker). The error is the plant's Fig. 8 metric (link ends
against the path at every whole-link insertion, mean over the steps). Then ``mcr-opt
measure`` on the camera run's frames, against the plant's own metric. Writes
benchmarks/results/camera_closed_loop.json.

    python benchmarks/camera_closed_loop.py --solutions out [--designs bile_duct pancreatic_duct]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from mcr_opt.camera.render import to_base_mm
from mcr_opt.camera.rigsim import CameraSim
from mcr_opt.cli import main
from mcr_opt.rig.instrument_sims import Plant, SimulatedRig
from mcr_opt.rig_conditions import RigCondition
from mcr_opt.replay.chain import ChainDesign, path_errors
from mcr_opt.solution import load_solution

ROOT = Path(__file__).resolve().parents[1]
CONDITION = RigCondition(label="0.5 mT y + 10 % stiffer", field_offset_T=(0, 5e-4, 0), stiffness_scale=1.1)


def one_run(solution: Path, tracker: str, tmp: Path, rate_hz: float):
    sol = load_solution(solution)
    design = ChainDesign(sol.link_length_m, sol.joint_stiffness, sol.moments_body_Am2, sol.base_rotation,
                         sol.base_origin_m)
    plant = Plant(design, np.eye(3) * 2.0, np.zeros(3), 200, CONDITION)
    camera = None
    if tracker == "camera":
        path_mm = to_base_mm(sol.path_points_m, sol.base_origin_m, sol.base_rotation)
        camera = CameraSim(tmp / "frames", tmp / "camera.toml", path_mm)
        camera.prepare()
    noise = 0.2 if tracker == "points-v1 0.2 mm" else 0.0
    with SimulatedRig(plant=plant, tracker_noise_mm=noise, tracker_seed=0, camera=camera) as sim:
        rig = tmp / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=rate_hz, reply_timeout_s=1.0))
        log = tmp / f"run-{time.monotonic_ns()}.jsonl"
        with contextlib.redirect_stdout(io.StringIO()):
            code = main(["run", str(solution), "--rig", str(rig), "--log", str(log), "--closed-loop"])
        sim.settle()
    steps, mean = path_errors(plant.frames, design, plant.S, sol.path_points_m)
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    rows = [e for e in rows if e["event"] == "row"]
    out = {"exit": code, "mean_mm": mean, "steps_mm": steps, "rows": len(rows),
           "unmeasured_rows": sum(1 for e in rows if e.get("measured_points_mm") is None)}
    if camera is not None:
        measured = tmp / "measured"
        with contextlib.redirect_stdout(io.StringIO()):
            mcode = main(["measure", str(tmp / "frames"), "--solution", str(solution), "--camera",
                          str(tmp / "camera.toml"), "-o", str(measured)])
        doc = json.loads((measured / "measure.json").read_text()) if mcode == 0 else {}
        out["measure"] = {"exit": mcode, "mean_mm": doc.get("mean_error_mm"),
                          "steps_mm": [s["error_mm"] for s in doc.get("steps", [])]}
    return out


def main_(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--solutions", default="out", help="folder with <design>/solution.json")
    p.add_argument("--designs", nargs="+", default=["bile_duct", "pancreatic_duct"])
    p.add_argument("--rate-hz", type=float, default=2.0)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "camera_closed_loop.json"))
    args = p.parse_args(argv)
    results = {"machine": platform.platform(), "condition": CONDITION.label, "rate_hz": args.rate_hz, "designs": {}}
    ok = True
    for name in args.designs:
        solution = Path(args.solutions) / name / "solution.json"
        runs = {}
        for tracker in ("points-v1", "points-v1 0.2 mm", "camera"):
            with tempfile.TemporaryDirectory() as tmp:
                runs[tracker] = one_run(solution, tracker, Path(tmp), args.rate_hz)
            r = runs[tracker]
            print(f"{name:16s} {tracker:18s} exit {r['exit']}  mean {r['mean_mm']:.3f} mm  steps "
                  f"{', '.join(f'{e:.3f}' for e in r['steps_mm'])}  unmeasured rows {r['unmeasured_rows']}", flush=True)
        cam, exact = runs["camera"], runs["points-v1"]
        diff = abs(cam["mean_mm"] - exact["mean_mm"])
        m = cam.get("measure", {})
        mdiff = abs(m["mean_mm"] - cam["mean_mm"]) if m.get("mean_mm") is not None else float("nan")
        print(f"{name:16s} camera - points-v1: {diff:.3f} mm; measure - plant: {mdiff:.3f} mm "
              f"(measured {m.get('mean_mm')}, steps {m.get('steps_mm')})", flush=True)
        results["designs"][name] = {"runs": runs, "camera_minus_points_v1_mm": diff, "measure_minus_plant_mm": mdiff}
        ok &= diff <= 0.1 and mdiff <= 0.1
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=1) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main_())
