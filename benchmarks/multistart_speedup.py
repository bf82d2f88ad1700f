"""Multistart: speed-up from 1 to 2 worker processes on the same problem and starts.

``multistart(problem)`` with the problem's ``workers`` set to 1 (in process) and to 2
(a process pool), same starts, same seed; each configuration from a cold in-process cache
(the formulation is made inside the timing, as a user's run would), alternated
``--repeat`` times, the median reported. Both must choose the same start (the multistart
is deterministic). The NLP disk cache (``mcr_opt/design/nlp_cache.py``) is a temporary
folder of this run's own: ``--nlp-cache warm`` (default) fills it once, untimed, so every
timed run loads the built solvers, as every solve after a problem shape's first does;
``cold`` empties it before each run, so every run builds them.

    python benchmarks/multistart_speedup.py [--formulation residual|insertion|least_squares]
                                            [--starts 16] [--repeat 3] [--nlp-cache warm|cold]
"""

from __future__ import annotations

import mcr_opt  # noqa: F401  first: one BLAS thread, set before numpy loads OpenBLAS

import argparse
import dataclasses
import multiprocessing
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from mcr_opt.design import multistart as ms
from mcr_opt.design.formulations import FORMULATIONS, settle
from mcr_opt.problem_reader import load_problem

from common import recorded_path, write_result

ROOT = Path(__file__).resolve().parents[1]


def _spin(n: int = 5_000_000) -> float:
    t0 = time.perf_counter()
    s = 0
    for i in range(n):
        s += i
    return time.perf_counter() - t0


def capacity() -> float:
    """Throughput of 2 processes over 1 on a pure-Python loop: the ceiling for any speed-up now.

    2.0 on two idle cores; less when other jobs hold the cores (measured beside the
    multistart, so a low speed-up can be told apart from a low ceiling).
    """
    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(1) as pool:
        one = pool.apply(_spin)
    with ctx.Pool(2) as pool:
        two = pool.map(_spin, [5_000_000, 5_000_000])
    return 2 * one / max(two)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default=str(ROOT / "problems" / "bile_duct.toml"))
    ap.add_argument("--formulation", default="residual", choices=tuple(FORMULATIONS))
    ap.add_argument("--starts", type=int, default=16)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--nlp-cache", choices=("warm", "cold"), default="warm")
    args = ap.parse_args()
    load = os.getloadavg()
    # nominal (robust=None): the multistart itself, not the robust stage on its best starts
    base = settle(dataclasses.replace(load_problem(args.problem), formulation=args.formulation,
                                      starts=args.starts, robust=None))
    cache = tempfile.mkdtemp(prefix="mcr-opt-cache-")
    os.environ["MCR_OPT_CACHE"] = cache
    if args.nlp_cache == "warm":
        ms._formulation(base)  # fills the disk cache, untimed
    ceiling = [capacity()]
    times = {1: [], 2: []}
    per_start = {1: [], 2: []}  # sum of the starts' own wall times: grows if the cores are shared
    chosen = {1: set(), 2: set()}
    for _ in range(args.repeat):
        for workers in (1, 2):
            ms._CACHE.clear()  # each run makes its formulation, as `mcr-opt solve` does
            if args.nlp_cache == "cold":
                shutil.rmtree(cache, ignore_errors=True)
            best, results, seconds = ms.multistart(dataclasses.replace(base, workers=workers), progress=False)
            times[workers].append(seconds)
            per_start[workers].append(sum(r.seconds for r in results))
            chosen[workers].add((best.index, round(best.replay.mean_spatial_error_mm, 9)))
            print(f"workers={workers}: {seconds:.2f} s, starts' own times sum to {per_start[workers][-1]:.2f} s "
                  f"(best start {best.index}, "
                  f"{best.replay.mean_spatial_error_mm:.3f} mm)", flush=True)
    ceiling.append(capacity())
    med = {w: statistics.median(t) for w, t in times.items()}
    shutil.rmtree(cache, ignore_errors=True)
    out = {"problem": recorded_path(args.problem), "formulation": args.formulation, "starts": args.starts,
           "nlp_cache": args.nlp_cache, "robust": None,
           "cpu_count": os.cpu_count(), "seconds": times, "median_s": med,
           "start_seconds_sum": per_start, "two_process_ceiling": ceiling, "speedup": med[1] / med[2],
           "same_answer": chosen[1] == chosen[2] and len(chosen[1]) == 1}
    print(f"{args.formulation}, {args.starts} starts: 1 worker {med[1]:.2f} s, 2 workers {med[2]:.2f} s "
          f"-> speed-up {out['speedup']:.2f}x (ideal 2 on {os.cpu_count()} cores); same answer: {out['same_answer']}")
    print(f"two-process ceiling of this machine right now (pure-Python loop, before/after): "
          f"{ceiling[0]:.2f}x / {ceiling[1]:.2f}x")
    write_result("multistart_speedup" + ("" if args.formulation == "residual" else f"_{args.formulation}"), out, load)


if __name__ == "__main__":
    main()
