"""What every benchmark records beside its numbers: the machine, its load, the versions."""

from __future__ import annotations

import json
import os
import platform
import sys
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
ROOT = RESULTS.parents[1]


def recorded_path(path, folder: str = "OUT") -> str:
    """A path as a results file records it: relative to the repository where it lies inside
    it, else as ``FOLDER/<last two parts>`` (the folder the user named, which another
    machine does not have), so that no results file holds this machine's paths."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(ROOT))
    except ValueError:
        return "/".join([folder, *p.parts[-2:]])


def machine() -> dict:
    import casadi
    import numpy

    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor()) if Path("/proc/cpuinfo").exists() else platform.processor()
    return {"nproc": os.cpu_count(), "cpu": cpu, "python": sys.version.split()[0], "numpy": numpy.__version__,
            "casadi": casadi.__version__, "platform": platform.platform(),
            "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS")}


def write_result(name: str, data: dict, load_before) -> Path:
    """benchmarks/results/NAME.json with the machine and the 1-min load average before/after."""
    data = {**data, "machine": machine(), "loadavg_1min": {"before": load_before[0], "after": os.getloadavg()[0]}}
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps(data, indent=1) + "\n")
    print(f"load average (1 min) {load_before[0]:.2f} before, {os.getloadavg()[0]:.2f} after; wrote {path}")
    return path
