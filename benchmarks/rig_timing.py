"""Rig timing: a 50-row run at 2 Hz and the switch-off latency of every fault path.

Runs the real ``python -m mcr_opt run`` in a subprocess against the simulated rig
(pseudo-terminals, real pyserial) and measures at the instruments, from the arrival
times of the commands (CLOCK_MONOTONIC, shared by both processes):

- period: between successive rows' ``CURR`` on supply x (target 500 ms, median within
  10 ms asked), and each row's offset from its absolute deadline ``t0 + r/2`` (drift);
- switch-off latency: from the fault (a supply vanishing mid-period, the inserter
  falling silent, a garbled reply, SIGTERM) to the last supply's ``OUTP OFF``; the bound
  asked is one period plus ``reply_timeout_s`` (0.5 + 1.0 s);
- with ``--drivers``: the bile-duct schedule (benchmarks/results/bile_duct_no_robust.solution.json,
  50 rows at 2 Hz) with each supply driver (``scpi``, ``kepco-bop``, ``tdk-genesys`` with
  polarity relays), every device addressed as a VISA resource (pyvisa-py on the ptys),
  the supplies driving 12 mH / 1.5 ohm / 20 V RL coils: the period between successive
  rows' ``G0`` at the inserter (the one command every driver's row ends with), the largest
  current flowing at any relay switch, and the state every axis ends in. Written to
  benchmarks/results/rig_timing_drivers.json.

    python benchmarks/rig_timing.py [--rows 50] [--drivers | --drivers-only]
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

from mcr_opt.rig.lab_sims import SWITCH_FRACTION
from mcr_opt.rig.instrument_sims import SUPPLY_KINDS, SimulatedRig

BILE_DUCT = Path(__file__).resolve().parent / "results" / "bile_duct_no_robust.solution.json"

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


def driver_run(supply: str) -> dict:
    """The bile-duct schedule on the simulated rig with one supply driver, as VISA resources."""
    with tempfile.TemporaryDirectory() as tmp, SimulatedRig(supply=supply) as sim:
        tmp = Path(tmp)
        rig = tmp / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=RATE_HZ, reply_timeout_s=TIMEOUT_S, visa=True))
        proc = subprocess.run([sys.executable, "-m", "mcr_opt", "run", str(BILE_DUCT), "--rig", str(rig),
                               "--log", str(tmp / "run.jsonl")], capture_output=True, text=True)
        sim.settle()
        assert proc.returncode == 0, proc.stderr
        log = [json.loads(line) for line in (tmp / "run.jsonl").read_text().splitlines()]
        t = np.array(sim.inserter.times("G0")[1:])  # after the probe: one per row
        periods = np.diff(t) * 1e3
        offsets = (t - t[0] - np.arange(len(t)) / RATE_HZ) * 1e3
        switches = [s for inst in sim.relays.values() for s in inst.responder.switches]
        currents = sim.coil_currents()
        return {"supply": supply, "rows": len(t), "median_ms": statistics.median(periods),
                "min_ms": float(periods.min()), "max_ms": float(periods.max()),
                "max_offset_ms": float(np.abs(offsets).max()),
                "relay_switches": len(switches),
                "largest_current_at_switch_A": max((s[2] for s in switches), default=None),
                "switch_limit_A": SWITCH_FRACTION * sim.rating_A if sim.relays else None,
                "end_currents_A": currents, "outputs_off": all(not i.responder.output_on for i in sim.supplies.values()),
                "off_under_current": sum(len(c.off_under_current) for c in sim.circuits.values()),
                "outcome": log[-1]["outcome"], "resources": sorted(log[0]["ports"].values())[:1]}


def print_driver(r: dict) -> None:
    sw = "" if r["relay_switches"] == 0 and r["switch_limit_A"] is None else (
        f"; {r['relay_switches']} relay switches, largest current at a switch {r['largest_current_at_switch_A']:.4f} A "
        f"(limit {r['switch_limit_A']:g} A)")
    print(f"  {r['supply']:<12} {r['rows']} rows: period median {r['median_ms']:.2f} ms, min {r['min_ms']:.2f}, "
          f"max {r['max_ms']:.2f}, largest offset {r['max_offset_ms']:.2f} ms; end: |I| max "
          f"{max(abs(c) for c in r['end_currents_A']):.2g} A, outputs off {r['outputs_off']}, "
          f"outputs switched off under current {r['off_under_current']}{sw}")


def drivers() -> None:
    import os

    from common import write_result

    load = os.getloadavg()
    print(f"bile-duct schedule ({BILE_DUCT.name}) at {RATE_HZ:g} Hz, every device a VISA resource:")
    results = []
    for supply in SUPPLY_KINDS:
        results.append(driver_run(supply))
        print_driver(results[-1])
    write_result("rig_timing_drivers", {"rate_hz": RATE_HZ, "runs": results}, load)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=50)
    parser.add_argument("--drivers", action="store_true", help="also the bile-duct run with each supply driver")
    parser.add_argument("--drivers-only", action="store_true", help="only the bile-duct run with each driver")
    args = parser.parse_args()
    if args.drivers_only:
        drivers()
        return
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
    if args.drivers:
        drivers()


if __name__ == "__main__":
    main()
