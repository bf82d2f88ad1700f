"""The README's first command, timed as a new user meets it.

``mcr-opt solve problems/bile_duct.toml -o OUT`` (figures and all), as a whole process:
first with an empty cache (``MCR_OPT_CACHE`` a fresh folder: the replay's C kernel is
compiled and every NLP built and compiled, as on a fresh machine after the install), then
``--runs`` times warm (the cache filled: every later solve of this problem shape). Also
reports the solve time the report itself states. Writes benchmarks/results/first_command.json.

    python benchmarks/first_command.py [--runs 2]
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import write_result

ROOT = Path(__file__).resolve().parents[1]


def timed(out: Path, cache: Path) -> dict:
    env = {**os.environ, "MCR_OPT_CACHE": str(cache)}
    start = time.perf_counter()
    done = subprocess.run(["mcr-opt", "solve", "problems/bile_duct.toml", "-o", str(out)], cwd=ROOT, env=env,
                          capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"mcr-opt solve failed: {done.stderr[-500:]}")
    solve = re.search(r"solve time ([0-9.]+) s", done.stdout)
    return {"wall_s": round(wall, 2), "solve_s": float(solve.group(1)) if solve else None}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=2, help="warm runs after the cold one (default 2)")
    args = p.parse_args(argv)
    load = os.getloadavg()
    with tempfile.TemporaryDirectory() as folder:
        cache = Path(folder) / "cache"
        cold = timed(Path(folder) / "out", cache)
        warm = [timed(Path(folder) / "out", cache) for _ in range(args.runs)]
    result = {"command": "mcr-opt solve problems/bile_duct.toml -o OUT", "cold": cold, "warm": warm,
              "warm_median_wall_s": statistics.median(w["wall_s"] for w in warm),
              "warm_median_solve_s": statistics.median(w["solve_s"] for w in warm)}
    print(f"cold (empty cache): {cold['wall_s']:.1f} s (solve {cold['solve_s']:.1f} s); warm median "
          f"{result['warm_median_wall_s']:.1f} s (solve {result['warm_median_solve_s']:.1f} s)")
    write_result("first_command", result, load)
    return 0


if __name__ == "__main__":
    sys.exit(main())
