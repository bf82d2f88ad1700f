"""Time and memory of ``mcr-opt centerline`` on a long duct (docs/anatomy.md, "Limits"):
a 330 mm two-turn helix (coil radius 25 mm), radius 2.5-3.5 mm, 64 facets around, rings
every 0.25 mm (169 000 triangles), run as the command in a child process; its peak
resident memory from the kernel's rusage. Writes benchmarks/results/anatomy_scale.json.
Run: ``PYTHONPATH=. python benchmarks/anatomy_scale.py``.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import ROOT, write_result  # noqa: E402

from mcr_opt.anatomy.tube import arc_length, sweep_tube  # noqa: E402


def main():
    load = os.getloadavg()
    th = np.linspace(0, 4 * np.pi, 4000)
    p = np.stack([25 * np.cos(th) - 25, 25 * np.sin(th), 8 * th], axis=1)
    s = arc_length(p)
    st = np.linspace(0, s[-1], int(s[-1] / 0.25))
    rings = np.stack([np.interp(st, s, p[:, k]) for k in range(3)], axis=1)
    mesh = sweep_tube(rings, 3.0 + 0.5 * np.sin(st / 10), 64)
    with tempfile.TemporaryDirectory() as tmp:
        stl = Path(tmp) / "long.stl"
        mesh.export(stl)
        args = ["centerline", "long.stl", "--start", "0", "0", "0", "--end", *(f"{v:.3f}" for v in p[-1]),
                "-o", "long.csv"]
        t0 = time.perf_counter()
        run = subprocess.run([sys.executable, "-m", "mcr_opt", *args], cwd=tmp, capture_output=True, text=True,
                             env={**os.environ, "PYTHONPATH": str(ROOT)})
        wall = time.perf_counter() - t0
        if run.returncode:
            raise SystemExit(run.stderr)
        rows = len((Path(tmp) / "long.csv").read_text().splitlines()) - 1
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    result = {"command": "mcr-opt " + " ".join(args), "length_mm": float(s[-1]), "faces": int(len(mesh.faces)),
              "rows": rows, "wall_s": wall, "peak_rss_MB": peak_mb, "printed": run.stdout.splitlines()[0]}
    print(result)
    write_result("anatomy_scale", result, load)


if __name__ == "__main__":
    main()
