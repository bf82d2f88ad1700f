"""Closed-loop runs against a tracker that answers wrong from a given row on (docs/closed_loop.md,
"Untrusted frames").

For each fault class (huge coordinates, tip first, stale frames, frozen frames extended by
a point, mirrored and folded frames, ``OK 0`` with the robot out, points 1e6 mm away, a
second object, ``ERR`` every other row, a tracker slower than its budget, and isolated
wrong frames below the threshold), runs the real ``mcr-opt run
--closed-loop`` on the simulated rig (real pyserial on pseudo-terminals) and reports: the
exit code and named fault, the rows closed / open loop, whether the coils ended safe
(every supply ``CURR 0`` then ``OUTP OFF``, inserter ``M0``), whether the log is valid
JSON, and the largest change of the correction between two rows (field sent minus the
schedule's, from the supplies' side of the log). Writes
benchmarks/results/tracker_faults.json.

    python benchmarks/tracker_faults.py --solution out/pancreatic_duct/solution.json [--from-row 5] [--rate-hz 10]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mcr_opt.cli import main
from mcr_opt.rig.instrument_sims import Plant, SimulatedRig
from mcr_opt.rig_conditions import RigCondition
from mcr_opt.replay.chain import ChainDesign
from mcr_opt.solution import load_solution

from common import recorded_path

ROOT = Path(__file__).resolve().parents[1]


def _parse(reply: str) -> np.ndarray:
    return np.array([[float(v) for v in p.split(",")] for p in reply.split()[2:]]).reshape(-1, 3)


def _fmt(points) -> str:
    return f"OK {len(points)}" + "".join(f" {x!r},{y!r},{z!r}" for x, y, z in np.asarray(points, float).tolist())


def _fold(points):
    j = len(points) // 2
    out = points.copy()
    out[j:] = points[j] - (points[j:] - points[j]) + np.array([0.3, 0.0, 0.0])
    return out


FAULTS = {
    "huge coordinates (x 1e154)": lambda reply, row, prev, start: _fmt(_parse(reply) * 1e154),
    "tip first": lambda reply, row, prev, start: _fmt(_parse(reply)[::-1]),
    "stale frame (the last one again)": lambda reply, row, prev, start: prev,
    "frozen, extended (the last frame plus a point)": lambda reply, row, prev, start: _fmt(
        np.vstack([_parse(prev), 2 * _parse(prev)[-1] - _parse(prev)[-2]])),
    "mirrored (x -> -x)": lambda reply, row, prev, start: _fmt(_parse(reply) * np.array([-1.0, 1.0, 1.0])),
    "folded back (the distal half along the proximal)": lambda reply, row, prev, start: _fmt(_fold(_parse(reply))),
    "OK 0 with the robot out": lambda reply, row, prev, start: "OK 0",
    "points 1e6 mm away": lambda reply, row, prev, start: _fmt(_parse(reply) + 1e6),
    "a second object (last 3 points)": lambda reply, row, prev, start: _fmt(
        np.vstack([_parse(reply)[:-3], [[30.0, 0.0, 40.0]] * 3])) if len(_parse(reply)) > 3 else reply,
    "ERR every other row": lambda reply, row, prev, start: "ERR glare" if (row - start) % 2 == 0 else reply,
    "isolated tip-first frames (rows +3, +4, +10)": lambda reply, row, prev, start: _fmt(_parse(reply)[::-1])
    if row - start in (3, 4, 10) else reply,
}


def one_run(solution: Path, fault: str, from_row: int, rate_hz: float, tmp: Path, delay_s: float = 0.0) -> dict:
    sol = load_solution(solution)
    design = ChainDesign(sol.link_length_m, sol.joint_stiffness, sol.moments_body_Am2, sol.base_rotation,
                         sol.base_origin_m)
    plant = Plant(design, np.eye(3) * 2.0, np.zeros(3), 200,
                  RigCondition(field_offset_T=(0, 5e-4, 0), stiffness_scale=1.1))
    with SimulatedRig(plant=plant, tracker_noise_mm=0.2, tracker_seed=0) as sim:
        if delay_s:
            sim.tracker.inject("delay", match="POINTS?", after=from_row + 1, delay_s=delay_s)
        else:
            real, corrupt = sim.tracker.responder.respond, FAULTS[fault]
            state = {"calls": 0, "prev": None}

            def respond(line):
                state["calls"] += 1
                row = state["calls"] - 2  # the first POINTS? is the probe
                reply = real(line)
                out = corrupt(reply, row, state["prev"], from_row) if row >= from_row else reply
                state["prev"] = reply
                return out

            sim.tracker.responder.respond = respond
        rig = tmp / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=rate_hz, reply_timeout_s=1.0))
        log = tmp / f"run-{time.monotonic_ns()}.jsonl"
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            code = main(["run", str(solution), "--rig", str(rig), "--log", str(log), "--closed-loop"])
        sim.settle()
        safe = all(inst.commands()[-2:] == ["CURR 0", "OUTP OFF"] for inst in sim.supplies.values()) and \
            sim.inserter.commands()[-1] == "M0"
    text = log.read_text().splitlines()
    try:
        entries = [json.loads(line, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c))) for line in text]
        valid = True
    except ValueError:
        entries, valid = [json.loads(line) for line in text], False
    rows = [e for e in entries if e["event"] == "row"]
    sched = np.array([r[1] for r in sol.schedule])
    corr = np.array([e["field_T"] for e in rows]).reshape(-1, 3) - sched[:len(rows)]
    jump = float(np.max(np.abs(np.diff(np.vstack([np.zeros(3), corr]), axis=0)), initial=0.0)) * 1e3
    end = entries[-1]
    return {"fault": fault, "exit": code, "outcome": end["outcome"], "reason": end["reason"],
            "rows_done": end["rows_done"], "rows": len(sched), **(end.get("closed_loop") or {}),
            "coils_safe": safe, "log_valid_json": valid, "max_correction_change_mT": jump}


def main_(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--solution", required=True)
    p.add_argument("--from-row", type=int, default=5)
    p.add_argument("--rate-hz", type=float, default=10.0)
    args = p.parse_args(argv)
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        cases = [(f, 0.0) for f in FAULTS] + [("tracker slower than its budget (+0.2 s)", 0.2)]
        for fault, delay in cases:
            r = one_run(Path(args.solution), fault, args.from_row, args.rate_hz, Path(tmp), delay)
            out.append(r)
            print(f"{fault:45s} exit {r['exit']} {r['outcome']:9s} rows {r['rows_done']:3d}/{r['rows']} "
                  f"closed {r.get('closed_loop_rows', '-')} open {r.get('open_loop_rows', '-')}  "
                  f"safe {r['coils_safe']}  json {r['log_valid_json']}  max step {r['max_correction_change_mT']:.3f} mT"
                  f"\n    {r['reason'][:160]}", flush=True)
    result = {"solution": recorded_path(args.solution, "FOLDER"), "from_row": args.from_row, "rate_hz": args.rate_hz,
              "plant": "0.5 mT stray y + 10 % stiffer", "python": sys.version.split()[0], "runs": out}
    path = ROOT / "benchmarks" / "results" / "tracker_faults.json"
    path.write_text(json.dumps(result, indent=1))
    print(f"wrote {path}")


if __name__ == "__main__":
    main_()
