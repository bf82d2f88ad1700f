"""Rig timing: a 50-row run at 2 Hz and the switch-off latency of every fault path.

Runs the real ``python -m mcr_opt run`` in a subprocess against the simulated rig
(pseudo-terminals, real pyserial) and measures at the instruments, from the arrival
times of the commands (CLOCK_MONOTONIC, shared by both processes):

- period: between successive rows' ``CURR`` on supply x (target 500 ms, median within
  10 ms asked), and each row's offset from its absolute deadline ``t0 + r/2`` (drift);
- switch-off latency: from the fault (a supply vanishing mid-period, the inserter
  falling silent, a garbled reply, SIGTERM) to the last supply's ``OUTP OFF``; the bound
  asked is one period plus ``reply_timeout_s`` (0.5 + 1.0 s).

    python benchmarks/rig_timing.py [--rows 50]
"""

from __future__ import annotations

import argparse
import json
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mcr_opt.rig.simulator import SimulatedRig

RATE_HZ, TIMEOUT_S = 2.0, 1.0


def solution(path: Path, n: int) -> Path:
    rows = [{"insertion_m": 0.001 * (r + 1), "field_T": [0.02 * np.cos(0.2 * r), 0.0, 0.02 * np.sin(0.2 * r)]}
            for r in range(n)]
    # The robot and increment bound the insertion (the runner refuses more): n mm of robot.
    path.write_text(json.dumps({"format": "mcr-opt/solution", "version": 1, "schedule": rows,
                                "robot": {"n_links": int(np.ceil(n / 10)), "link_length_m": 0.01},
                                "insertion": {"increment_m": 0.001, "rate_hz": RATE_HZ}}))
    return path


def start_run(sim: SimulatedRig, tmp: Path, n: int) -> subprocess.Popen:
    rig = tmp / "rig.toml"
    rig.write_text(sim.rig_toml(rate_hz=RATE_HZ, reply_timeout_s=TIMEOUT_S))
    return subprocess.Popen([sys.executable, "-m", "mcr_opt", "run", str(solution(tmp / "sol.json", n)),
                             "--rig", str(rig), "--log", str(tmp / "run.jsonl")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def wait_rows(sim: SimulatedRig, rows: int) -> None:
    """Until the inserter has acknowledged ``rows`` rows (plus its start probe)."""
    deadline = time.monotonic() + 30
    while len(sim.inserter.times("G0")) < rows + 1:
        if time.monotonic() > deadline:
            raise RuntimeError("the run did not start; is `python -m mcr_opt` importable?")
        time.sleep(0.002)


def off_time(sim: SimulatedRig, lost=()) -> float:
    return max(inst.times("OUTP OFF")[-1] for a, inst in sim.supplies.items() if a not in lost)


def normal_run(n: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp, SimulatedRig() as sim:
        proc = start_run(sim, Path(tmp), n)
        err = proc.communicate()[1]
        sim.settle()
        assert proc.returncode == 0, err
        t = np.array(sim.supplies["x"].times("CURR")[1:n + 1])  # skip the start's CURR 0
    periods = np.diff(t) * 1e3
    offsets = (t - t[0] - np.arange(n) / RATE_HZ) * 1e3
    return {"rows": n, "median_ms": statistics.median(periods), "min_ms": periods.min(),
            "max_ms": periods.max(), "mean_ms": periods.mean(),
            "max_offset_ms": np.abs(offsets).max(), "last_offset_ms": offsets[-1]}


def fault_run(kind: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp, SimulatedRig() as sim:
        lost = ()
        if kind == "inserter silent":
            sim.inserter.inject("silent", match="G0", after=4)  # from row 3 on
        elif kind == "garbled reply":
            sim.inserter.inject("garble", match="G0", after=4)
        proc = start_run(sim, Path(tmp), 12)
        wait_rows(sim, 3)
        if kind == "supply vanishes":
            time.sleep(0.2)  # mid-period: the worst is just after a row was sent
            sim.supplies["y"].vanish()
            while sim.supplies["y"].vanished_at is None:
                time.sleep(0.001)
            fault_at, lost = sim.supplies["y"].vanished_at, ("y",)
        elif kind == "SIGTERM":
            time.sleep(0.2)
            fault_at = time.monotonic()
            proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=30)
        sim.settle()
        if kind in ("inserter silent", "garbled reply"):
            fault_at = sim.inserter.times("G0")[4]  # the unanswered / garbled row's move
        log = [json.loads(line) for line in (Path(tmp) / "run.jsonl").read_text().splitlines()]
        off = all(inst.responder.current_A == 0 and not inst.responder.output_on
                  for a, inst in sim.supplies.items() if a not in lost)
        return {"fault": kind, "exit": code, "latency_s": off_time(sim, lost) - fault_at,
                "all_off": off, "inserter_M0": sim.inserter.commands()[-1] == "M0",
                "rows_logged": log[-1]["rows_done"], "reason": log[-1]["reason"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=50)
    args = parser.parse_args()
    r = normal_run(args.rows)
    print(f"{r['rows']} rows at {RATE_HZ:g} Hz: period median {r['median_ms']:.2f} ms, "
          f"min {r['min_ms']:.2f}, max {r['max_ms']:.2f}, mean {r['mean_ms']:.3f}; "
          f"largest offset from the absolute deadline {r['max_offset_ms']:.2f} ms, "
          f"last row {r['last_offset_ms']:+.2f} ms")
    bound = 1 / RATE_HZ + TIMEOUT_S
    print(f"switch-off latency (bound: one period + reply_timeout_s = {bound:.1f} s):")
    for kind in ("supply vanishes", "inserter silent", "garbled reply", "SIGTERM"):
        f = fault_run(kind)
        print(f"  {f['fault']:<16} {f['latency_s'] * 1e3:7.1f} ms  exit {f['exit']:<3} "
              f"supplies off: {f['all_off']}, inserter M0: {f['inserter_M0']}, "
              f"rows logged {f['rows_logged']}  ({f['reason'][:70]})")


if __name__ == "__main__":
    main()
