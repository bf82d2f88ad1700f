"""How much a design depends on the machine's floating point: the same solve, seed and
worker count under different OpenBLAS kernels (``OPENBLAS_CORETYPE``: what another CPU
would run), which round differently in the last bits.

    python benchmarks/fp_sensitivity.py [--problems bile_duct ...] [--kernels default Prescott ...]
                                        [--out OUT] [-- EXTRA SOLVE FLAGS]

Each run is the real ``mcr-opt solve`` (figures off). Writes
benchmarks/results/fp_sensitivity.json (per problem and kernel: nominal error, worst
declared rig error, starts converged, the per-start objectives) and prints a table. The
spread between kernels is the spread a user sees between machines; the headline test's
tolerance (tests/test_headline.py) must cover it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import recorded_path, write_result  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
# kernels any x86-64 machine with AVX2 can run (OpenBLAS falls back where one cannot)
KERNELS = ["default", "Prescott", "Nehalem", "Sandybridge", "Haswell"]


def run(problem: str, kernel: str, out: Path, extra: list[str]) -> dict:
    folder = out / f"{problem}_{kernel}"
    env = dict(os.environ)
    env.pop("OPENBLAS_CORETYPE", None)
    if kernel != "default":
        env["OPENBLAS_CORETYPE"] = kernel
    cmd = [sys.executable, "-m", "mcr_opt", "solve", f"problems/{problem}.toml", "-o", str(folder),
           "--no-figures", "--no-progress", *extra]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env=env, cwd=ROOT)
    sol = json.loads((folder / "solution.json").read_text())
    m, robust = sol["metrics"], sol["design"].get("robust") or {}
    return {"problem": problem, "kernel": kernel, "command": " ".join(["mcr-opt", *cmd[3:5], recorded_path(folder),
                                                                       *cmd[7:]]),
            "mean_error_mm": m["mean_spatial_error_mm"], "worst_mm": robust.get("worst_mm"),
            "starts_converged": m["starts_converged"],
            "start_objectives": [s["objective"] for s in sol["starts"]]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--problems", nargs="*", default=["bile_duct", "pancreatic_duct"])
    ap.add_argument("--kernels", nargs="*", default=KERNELS)
    ap.add_argument("--out", default="out/fp_sensitivity")
    ap.add_argument("extra", nargs="*", help="flags passed on to mcr-opt solve (after --)")
    args = ap.parse_args()
    load = os.getloadavg()
    out = Path(args.out).resolve()
    rows = []
    print("| problem | kernel | mean error [mm] | worst rig error [mm] | converged |\n| --- | --- | --- | --- | --- |")
    for problem in args.problems:
        for kernel in args.kernels:
            r = run(problem, kernel, out, args.extra)
            rows.append(r)
            worst = "-" if r["worst_mm"] is None else f"{r['worst_mm']:.3f}"
            print(f"| {problem} | {kernel} | {r['mean_error_mm']:.3f} | {worst} | {r['starts_converged']} |", flush=True)
    spread = {}
    for problem in args.problems:
        mine = [r for r in rows if r["problem"] == problem]
        spread[problem] = {key: max(r[key] for r in mine) - min(r[key] for r in mine)
                           for key in ("mean_error_mm", "worst_mm") if all(r[key] is not None for r in mine)}
    write_result("fp_sensitivity", {"runs": rows, "spread_mm": spread}, load)


if __name__ == "__main__":
    main()
