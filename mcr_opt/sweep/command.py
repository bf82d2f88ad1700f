"""``mcr-opt sweep SWEEP.toml -o OUT [--scheduler ADDRESS] [--workers N]``.

Every grid point is one independent multistart (one process, one thread) on a Dask
cluster: a local one by default (``--workers`` processes, one thread each, since IPOPT
with MUMPS is not thread-safe), or an existing one at ``--scheduler ADDRESS`` (start its
workers with ``--nthreads 1``). Writes ``OUT/sweep.csv`` (one row per grid point, grid
order), ``OUT/sweep.json`` (the same with the study's settings) and ``OUT/heatmap.png``.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import os
import time
from pathlib import Path

from ..errors import InputError
from ..fileio import OutputFolder, atomic_write_json, atomic_write_text

OUTPUT_FILES = ("sweep.csv", "sweep.json", "heatmap.png")  # what OUT may hold


def add_arguments(p):
    p.add_argument("sweep", metavar="SWEEP.toml", help="sweep file (docs/sweep.md)")
    p.add_argument("-o", "--out", metavar="OUT", required=True, help="folder for sweep.csv and heatmap.png")
    p.add_argument("--scheduler", metavar="ADDRESS", help="use an existing Dask cluster (tcp://host:port)")
    p.add_argument("--workers", type=int, help="local cluster processes (default: one per core)")


def csv_text(rows) -> str:
    from .study import COLUMNS

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    return buf.getvalue()


def _json_row(row: dict) -> dict:
    """A row for sweep.json: a metric a failed point could not give (NaN) is null there,
    since JSON has no NaN (and the writer refuses one); the CSV keeps "nan"."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()}


def run(args) -> int:
    from .spec import load_sweep

    if args.workers is not None and not 1 <= args.workers <= 256:
        raise InputError("--workers", None, f"must be 1..256, got {args.workers}")
    if args.scheduler is not None and args.workers is not None:
        raise InputError("--workers", None, "only for the local cluster, not with --scheduler")
    spec = load_sweep(args.sweep)
    out = Path(args.out)
    # before the study: a sweep's hours must not end in "cannot write"; OUT is then
    # replaced as a unit, so a failed or killed sweep leaves the previous one intact
    folder = OutputFolder(out, owned=OUTPUT_FILES)

    from distributed import Client, LocalCluster

    from .figure import heatmap
    from .study import run_sweep

    points = spec.points()
    t0 = time.perf_counter()
    cluster = None
    if args.scheduler:
        client = Client(args.scheduler, timeout="20s")
        where = f"scheduler {args.scheduler}"
    else:
        n = min(args.workers or os.cpu_count() or 1, len(points))
        # processes, one thread each: MUMPS is not thread-safe, and BLAS stays at one
        # thread (the package's import-time setting is inherited by the workers)
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR)
        client = Client(cluster)
        where = f"local cluster, {n} worker processes"
    second = "bending moduli" if spec.second_axis == "ex_kPa" else "field limits"
    print(f"{spec.name}: {len(points)} points ({len(spec.ez_over_ex)} Ez/Ex x {len(spec.second_values)} "
          f"{second}) of {spec.problem.name}, {spec.problem.formulation}, {spec.problem.starts} starts; {where}",
          flush=True)
    try:
        rows = run_sweep(spec, client, report=lambda s: print(s, flush=True))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    seconds = time.perf_counter() - t0
    with folder.staging() as tmp:
        atomic_write_text(tmp / "sweep.csv", csv_text(rows))
        atomic_write_json(tmp / "sweep.json", {
            "format": "mcr-opt/sweep", "version": 1, "name": spec.name, "sweep_file": spec.file,
            "problem": spec.problem.name, "formulation": spec.problem.formulation, "starts": spec.problem.starts,
            "seed": spec.problem.seed, "ez_over_ex": spec.ez_over_ex, "max_field_mT": spec.max_field_mT,
            "ex_kPa": spec.ex_kPa or None, "robust_design": spec.problem.robust is not None,
            "score": None if spec.score is None else {"monte_carlo": spec.score["monte_carlo"],
                                                      "seed": spec.score["seed"],
                                                      "robust": spec.score["robust"].to_json()},
            "wall_time_s": seconds, "cluster": where, "rows": [_json_row(r) for r in rows]})
        heatmap(spec, rows, tmp / "heatmap.png")
    print(f"{len(rows)} points in {seconds:.1f} s; wrote {out / 'sweep.csv'}, {out / 'heatmap.png'}")
    return 0
