"""Seeded, space-filling multistart over processes; the best start chosen by its replay.

IPOPT with MUMPS is not thread-safe, so starts run in worker processes, each of which
builds the formulation once (cached per process) and then solves its share of starts.
Start points are a scrambled Latin hypercube drawn from the problem's seed, so the same
seed gives the same starts and the same answer on any number of workers (results are
ordered by start index before the choice). Every start's design is replayed on the
replay's default resolution, under every rig condition designed against, and the best
is chosen by that replay, never by an NLP objective.

A stopped solve (Ctrl-C, SIGTERM, SIGHUP) terminates its workers at once; workers also
die with their parent, so none is left orphaned (:mod:`mcr_opt.workers`).
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import signal
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

import numpy as np
from scipy.stats import qmc

from ..rig_conditions import NOMINAL
from ..replay.chain import ReplayResult, replay
from ..workers import init_worker, terminate
from .chain import chain_design
from .formulation_base import DROPPED, DesignResult
from .formulations import formulation_for
from .paths import path_points_world

REPLAY_SEGMENTS = 10  # docs/file-formats.md: metrics come from the replay at default resolution


@dataclass
class StartResult:
    index: int
    design: DesignResult
    replay: ReplayResult  # nominal
    condition_replays: list  # one ReplayResult per designed-against condition (nominal first)
    objective_value: float  # the robust objective over condition_replays' mean errors [mm]
    seconds: float

    @property
    def directions(self):
        return self.design.directions

    @property
    def schedule(self):
        return self.design.schedule

    @property
    def converged(self) -> bool:
        return self.design.converged

    @property
    def dropped(self) -> bool:
        """Left after its probe, far behind the best start."""
        return self.design.status == DROPPED

    @property
    def capped(self) -> bool:
        """Stopped by the iteration guard, neither converged nor dropped."""
        return self.design.status == "Maximum_Iterations_Exceeded"

    @property
    def stable_in_all(self) -> bool:
        return all(r.stable_throughout for r in self.condition_replays)

    @property
    def rank_key(self):
        """Stable (in every condition) first, then the robust objective, then the index."""
        err = self.objective_value
        return (not self.stable_in_all, err if np.isfinite(err) else np.inf, self.index)


_CACHE: dict = {}


def _shape_key(problem) -> tuple:
    """Everything the built formulation depends on (not seeds, starts or workers)."""
    def arr(a):
        return None if a is None else np.asarray(a, dtype=float).tobytes()

    return (problem.formulation, problem.field_parametrization, problem.robot, problem.profile,
            arr(problem.fixed_directions), problem.max_field_T, arr(problem.fixed_field_T),
            problem.max_field_change_T, arr(problem.path_joint_angles_rad), problem.design_steps,
            problem.increment_m, arr(problem.base_rotation), arr(problem.base_origin_m),
            problem.max_evaluations, repr(problem.robust and problem.robust.to_json()),
            repr(sorted(problem.ipopt_options.items())), repr(problem.environment.to_json()),
            repr(problem.lumen and problem.lumen.to_json()))


def design_conditions(problem) -> list:
    """The rig conditions a design is made for: nominal, then the [robust] scenarios."""
    return problem.robust.scenarios() if problem.robust is not None else [NOMINAL]


def _formulation(problem):
    key = _shape_key(problem)
    if key not in _CACHE:
        _CACHE.clear()
        _CACHE[key] = formulation_for(problem, design_conditions(problem))
    return _CACHE[key]


# The best nominal starts carried on to the robust stage: a fixed number, so that a seed
# gives the same design on any number of workers. 4, measured (docs/design.md, "Robust
# design"): with 2, which of the ducts' nominal designs reached the robust stage changed with
# the last bits of the floating point (another CPU's BLAS kernels), and the pancreatic
# design with it (worst rig error 0.63-0.93 mm); with 4 the best robust design is found
# from the same start on every kernel tried, at a few seconds more.
ROBUST_STARTS = 4


@dataclass
class Probe:
    """A start's first iterations (:meth:`Formulation.probe`), to be resumed or dropped."""

    index: int
    design: DesignResult
    seconds: float


def probe_start(problem, index: int, sample: np.ndarray) -> Probe:
    t0 = time.perf_counter()
    form = _formulation(problem)
    return Probe(index, form.probe(form.start(sample)), time.perf_counter() - t0)


def finish_start(problem, probe: Probe, dropped: bool) -> StartResult:
    """A probed start carried on to the solver's tolerances, or, ``dropped`` (far behind the
    best), left where it is; either way checked by replay."""
    t0 = time.perf_counter()
    if dropped:
        design = dataclasses.replace(probe.design, converged=False, status=DROPPED,
                                     info={**(probe.design.info or {}), "dropped": True})
    else:
        design = _formulation(problem).resume(probe.design)
    result = _checked(problem, probe.index, design, t0)
    result.seconds += probe.seconds
    return result


def dropped_probes(probes: list, drop_ratio: float | None) -> set[int]:
    """The indices of the probes to drop: those not converged whose objective is more than
    ``drop_ratio`` times the best probe's (none, with None). Decided on all probes at once:
    the same on any number of workers."""
    best = min((p.design.objective for p in probes if np.isfinite(p.design.objective)), default=np.inf)
    if drop_ratio is None:
        return set()
    return {p.index for p in probes if not p.design.converged and not p.design.objective <= drop_ratio * best}


def robustify_start(problem, start: StartResult) -> StartResult:
    """Carry one start's nominal design on to the robust stage, and check it again."""
    t0 = time.perf_counter()
    result = _checked(problem, start.index, _formulation(problem).robustify(start.design), t0)
    result.seconds += start.seconds
    return result


def _checked(problem, index, design, t0) -> StartResult:
    chain, path = chain_design(problem, design.directions), path_points_world(problem)
    replays = [replay(chain, design.schedule, REPLAY_SEGMENTS, path, condition=c) for c in design_conditions(problem)]
    errors = [r.mean_spatial_error_mm for r in replays]
    value = problem.robust.robust_objective.value(errors) if problem.robust is not None else errors[0]
    return StartResult(index, design, replays[0], replays, float(value), time.perf_counter() - t0)


def start_samples(problem) -> np.ndarray:
    dim = _formulation(problem).sample_dim
    if dim == 0:
        return np.zeros((1, 0))  # nothing to vary: one start is the answer
    return qmc.LatinHypercube(d=dim, seed=problem.seed).random(problem.starts)


def _worker_init():
    init_worker()
    _CACHE.clear()


def _probe_indexed(args):
    problem, index, sample = args
    return probe_start(problem, index, sample)


def _finish_indexed(args):
    problem, probe, dropped = args
    return finish_start(problem, probe, dropped)


def _robustify_indexed(args):
    problem, start = args
    return robustify_start(problem, start)


class Stopped(Exception):
    """SIGTERM or SIGHUP during a solve (the workers have been ended)."""

    def __init__(self, signum):
        super().__init__(signal.Signals(signum).name)
        self.signal = signal.Signals(signum)


def _raise_stop(signum, frame):
    raise Stopped(signum)


def multistart(problem, progress=True):
    """Run every start; returns (best, all results by index, wall time [s]). ``progress``:
    True for a tqdm bar, False for none, or an object with tqdm's ``update``,
    ``set_postfix_str``, ``set_description``, ``close`` and ``total``."""
    t0 = time.perf_counter()
    samples = start_samples(problem)
    workers = problem.workers or min(len(samples), os.cpu_count() or 1)
    jobs = [(problem, i, s) for i, s in enumerate(samples)]
    results: list[StartResult] = []
    bar = None
    if progress and hasattr(progress, "update"):
        bar = progress  # a bar-like object of the caller's (mcr_opt.api.LineProgress for logs)
        bar.total = len(jobs)
    elif progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc=f"{problem.name} [{problem.formulation}]", unit="start",
                   dynamic_ncols=True, leave=False)
    try:
        # every start is probed; those far behind the best probe are dropped, the rest
        # resumed to the solver's tolerances (both decided on all probes at once)
        probes: list[Probe] = []
        _run(_probe_indexed, jobs, workers, probes, None)
        probes.sort(key=lambda p: p.index)
        dropped = dropped_probes(probes, _formulation(problem).drop_ratio)
        _run(_finish_indexed, [(problem, p, p.index in dropped) for p in probes], workers, results, bar)
        if problem.robust is not None:
            # the robust stage costs several nominal solves: only the best nominal
            # starts (by their replay under every condition) are carried on to it. (Carrying
            # the best nominal design instead of the second best off-nominal was measured on
            # the pancreatic duct: its passes end at 16.8 mm worst, against 0.60 mm.)
            chosen = sorted(results, key=lambda r: r.rank_key)[:ROBUST_STARTS]
            if bar is not None:
                bar.total += len(chosen)
                bar.set_description(f"{problem.name} [{problem.formulation}, robust]")
            robust: list[StartResult] = []
            _run(_robustify_indexed, [(problem, r) for r in chosen], workers, robust, bar)
            by_index = {r.index: r for r in results}
            by_index.update({r.index: r for r in robust})
            results = list(by_index.values())
    finally:
        if bar is not None:
            bar.close()
    results.sort(key=lambda r: r.index)
    best = min(results, key=lambda r: r.rank_key)
    return best, results, time.perf_counter() - t0


def _run(fn, jobs, workers, results, bar):
    """fn(job) for every job, in this process or a pool; appends to results."""
    if workers <= 1 or len(jobs) == 1:
        for job in jobs:
            results.append(fn(job))
            _tick(bar, results)
    else:
        _run_pool(fn, jobs, workers, results, bar)


def _run_pool(fn, jobs, workers, results, bar):
    ctx = multiprocessing.get_context("fork" if os.name == "posix" else "spawn")
    old = {s: signal.signal(s, _raise_stop) for s in (signal.SIGTERM, signal.SIGHUP)}
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init)
    try:
        futures = [pool.submit(fn, job) for job in jobs]
        for fut in as_completed(futures):
            results.append(fut.result())
            _tick(bar, results)
    except BaseException:
        terminate(pool)  # stopped or failed: end the workers now, not after their current start
        raise
    else:
        pool.shutdown(wait=True)
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


def _tick(bar, results):
    if bar is None:
        return
    best = min(results, key=lambda r: r.rank_key)
    bar.set_postfix_str(f"best {best.objective_value:.2f} mm")
    bar.update(1)
