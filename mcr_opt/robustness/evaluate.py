"""One design replayed under many rig conditions: the declared scenarios and Monte-Carlo draws.

A design's nominal replay says what the model does; docs/findings.md shows that what the rig
does can be a different branch entirely (the pancreatic design: 0.45 mm nominal, 18.7 mm
with a 0.5 mT stray field). So a design is judged by its replay under every corner
scenario of the declared error classes (one error at a time, full size, both signs) and
under random draws with every class at once (uniform within its size), each with the
small random imperfections every real robot has (docs/findings.md, imperfections).

Every condition is one independent replay (0.1-0.3 s on the named problems), so they run
in a process pool (fork: the design is inherited, not pickled per task), one BLAS thread
per worker (the workers already fill the cores). Workers ignore Ctrl-C; the parent
terminates them on any exception, so an interrupt stops everything at once and leaves
no result behind.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, replace

import numpy as np

from ..rig_conditions import Imperfection, RigCondition, RobustSpec
from ..workers import init_worker, terminate
from ..replay.chain import ChainDesign, replay, whole_link_frames

DEFAULT_IMPERFECTION_DEG = 0.006  # docs/findings.md, imperfections: ~1e-4 rad, what a real robot always has
SERIAL_BELOW = 3  # fewer conditions than this: not worth starting processes


@dataclass
class ConditionResult:
    """The replay of the design under one rig condition, reduced to what a report needs."""

    condition: RigCondition
    mean_error_mm: float
    step_errors_mm: list  # per design step t = 1..N
    stable: bool  # every frame's equilibrium stable
    converged: bool  # every equilibrium solved to tolerance
    max_twist_deg: float
    final_points_m: np.ndarray  # (n_segments + 1, 3) world: the shape at the last row
    step_points_m: dict = field(default_factory=dict)  # t -> link-end points (t + 1, 3) world
    min_clearance_mm: float | None = None  # in the lumen, smallest over the robot and the insertion
    max_contact_force_mN: float = 0.0  # the lumen wall's largest total force

    @property
    def worst_step(self) -> tuple[int, float]:
        """(design step t, its error [mm]) of the largest step error."""
        if not self.step_errors_mm:
            return 0, float("nan")
        i = int(np.argmax(self.step_errors_mm))
        return i + 1, float(self.step_errors_mm[i])

    def to_json(self, points: bool = True) -> dict:
        t, e = self.worst_step
        out = {"label": self.condition.label, "condition": self.condition.to_json(),
               "mean_spatial_error_mm": self.mean_error_mm, "step_mean_error_mm": list(self.step_errors_mm),
               "worst_step": t, "worst_step_error_mm": e, "stable_throughout": self.stable,
               "all_converged": self.converged, "max_twist_deg": self.max_twist_deg,
               "min_clearance_mm": self.min_clearance_mm, "max_contact_force_mN": self.max_contact_force_mN}
        if points:
            out["final_points_m"] = self.final_points_m
        return out


def replay_condition(design: ChainDesign, schedule, path_points_m, condition: RigCondition,
                     segments_per_link: int = 10, contact=None, model=None) -> ConditionResult:
    """Replay ``schedule`` on a rig with ``condition`` (in the lumen ``contact``, when given:
    :func:`mcr_opt.replay.contact.lumen_contact`) and keep what the report needs.
    ``model``: a :class:`~mcr_opt.replay.models.ReplayModel` (default: the chain)."""
    placed, rest = condition.placed(design)  # a base pose moves the robot, not the path
    if model is None:
        r = replay(placed, schedule, segments_per_link, path_points_m, condition=rest, contact=contact)
    else:
        r, _ = model.replay(placed, schedule, segments_per_link, path_points_m, rest, contact)
    S = segments_per_link
    steps = {t: f.points_m[::S][:t + 1] for t, f in whole_link_frames(r.frames, design.link_length_m,
                                                                       design.n_links).items()}
    lumen = r.contact_metrics()
    return ConditionResult(condition, float(r.mean_spatial_error_mm), [float(e) for e in r.step_mean_error_mm],
                           bool(r.stable_throughout), bool(r.all_converged), float(r.max_twist_deg),
                           np.asarray(r.frames[-1].points_m), steps, lumen["min_clearance_mm"],
                           float(lumen["max_contact_force_mN"]))


# ----------------------------------------------------------------------------- conditions
def draw_spec(spec: RobustSpec, imperfection_deg: float) -> RobustSpec:
    """The spec the Monte-Carlo draws come from: ``spec``, plus random imperfections of
    ``imperfection_deg`` unless the spec declares its own (declared sizes win)."""
    if imperfection_deg <= 0 or any(isinstance(c, Imperfection) for c in spec.classes):
        return spec
    return replace(spec, classes=tuple(spec.classes) + (Imperfection(imperfection_deg),))


def draw_conditions(spec: RobustSpec, n: int, seed: int, imperfection_deg: float) -> list[RigCondition]:
    """``n`` seeded draws, every class at once (:meth:`RobustSpec.draws`), with imperfections."""
    return draw_spec(spec, imperfection_deg).draws(n, seed) if n else []


def scenario_conditions(spec: RobustSpec, imperfection_deg: float, seed: int,
                        declared: list[RigCondition] | None = None) -> list[tuple[RigCondition, bool]]:
    """``(condition, declared)``: the declared scenarios (a solution's own list, else the
    spec's corners, nominal first), and, when the spec has no imperfection class, one
    imperfect-nominal row (not declared): it separates what the imperfection alone does
    from what the rig errors do."""
    conds = list(declared) if declared is not None else spec.scenarios(include_nominal=True)
    if not any(c.is_nominal for c in conds):
        conds.insert(0, RigCondition())
    out = [(c, True) for c in conds]
    if imperfection_deg > 0 and not any(isinstance(c, Imperfection) for c in spec.classes):
        out.append((RigCondition(label=f"imperfect {imperfection_deg:g} deg (seed {seed + 1})",
                                 imperfection_rad=float(np.radians(imperfection_deg)),
                                 imperfection_seed=seed + 1), False))
    return out


# ----------------------------------------------------------------------------- parallel runs
_JOB: tuple | None = None  # (design, schedule, path, S, contact) in a worker, set by _worker_init


def _worker_init(job):
    global _JOB
    init_worker()
    _JOB = job


def _worker_run(index_condition):
    index, condition = index_condition
    design, schedule, path, S, contact, model = _JOB
    return index, replay_condition(design, schedule, path, condition, S, contact, model)


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def run_conditions(design: ChainDesign, schedule, path_points_m, conditions: list[RigCondition],
                   segments_per_link: int = 10, workers: int | None = None,
                   progress: bool = False, desc: str = "robustness", contact=None,
                   model=None) -> list[ConditionResult]:
    """Replay under every condition (in order), over ``workers`` processes (default: every
    core). Any exception, Ctrl-C included, terminates the workers before it propagates."""
    workers = min(workers or default_workers(), len(conditions))
    bar = None
    if progress and conditions:
        from tqdm import tqdm

        bar = tqdm(total=len(conditions), desc=desc, unit="replay", dynamic_ncols=True, leave=False,
                   file=sys.stderr)
    try:
        # a daemonic process (a Dask or multiprocessing worker calling solve) may not
        # have children: there, as on one core, the replays run in this process
        if (workers <= 1 or len(conditions) < SERIAL_BELOW or os.name != "posix"
                or multiprocessing.current_process().daemon):
            results = []
            for c in conditions:
                results.append(replay_condition(design, schedule, path_points_m, c, segments_per_link, contact,
                                                model))
                if bar is not None:
                    bar.update(1)
            return results
        return _run_pool(design, schedule, path_points_m, conditions, segments_per_link, workers, bar, contact,
                         model)
    finally:
        if bar is not None:
            bar.close()


def _run_pool(design, schedule, path, conditions, S, workers, bar, contact=None, model=None) -> list[ConditionResult]:
    ctx = multiprocessing.get_context("fork")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                               initargs=((design, schedule, path, S, contact, model),))
    results: list = [None] * len(conditions)
    try:
        futures = [pool.submit(_worker_run, (i, c)) for i, c in enumerate(conditions)]
        for fut in as_completed(futures):
            i, r = fut.result()
            results[i] = r
            if bar is not None:
                bar.update(1)
    except BaseException:
        terminate(pool)
        raise
    pool.shutdown(wait=True)
    return results


# ----------------------------------------------------------------------------- the evaluation
def distribution(results: list[ConditionResult]) -> dict | None:
    """Median, 95th percentile, worst and fraction stable of the draws' mean errors."""
    if not results:
        return None
    e = np.array([r.mean_error_mm for r in results], dtype=float)
    worst = int(np.nanargmax(e)) if np.any(np.isfinite(e)) else 0
    out = {"median_mm": float(np.median(e)), "p95_mm": float(np.percentile(e, 95)),
           "worst_mm": float(e[worst]), "worst_draw": worst, "mean_mm": float(np.mean(e)),
           "fraction_stable": float(np.mean([r.stable for r in results])),
           "fraction_converged": float(np.mean([r.converged for r in results]))}
    if results[0].min_clearance_mm is not None:  # in a lumen: the clearance beside the error
        c = np.array([r.min_clearance_mm for r in results], dtype=float)
        out.update({"min_clearance_median_mm": float(np.median(c)), "min_clearance_p5_mm": float(np.percentile(c, 5)),
                    "min_clearance_worst_mm": float(np.min(c)), "fraction_contact_free": float(np.mean(c >= 0.0)),
                    "max_contact_force_worst_mN": float(max(r.max_contact_force_mN for r in results))})
    return out


@dataclass
class Robustness:
    """Everything a robustness report says about one design."""

    spec: RobustSpec
    spec_source: str  # where the spec came from: "solution", "<problem file>", "default"
    scenarios: list  # ConditionResult, the table's rows
    declared: list  # bool per scenario: declared (True) or the added imperfect row
    draws: list  # ConditionResult per Monte-Carlo draw
    seed: int
    imperfection_deg: float
    segments_per_link: int
    path_points_m: np.ndarray

    @property
    def nominal(self) -> ConditionResult:
        return next(r for r in self.scenarios if r.condition.is_nominal)

    @property
    def worst_scenario(self) -> ConditionResult:
        """Unstable before stable, then the largest mean error."""
        return max(self.scenarios, key=lambda r: (not r.stable, np.nan_to_num(r.mean_error_mm, nan=np.inf)))

    @property
    def monte_carlo(self) -> dict | None:
        return distribution(self.draws)

    def to_json(self) -> dict:
        worst = self.worst_scenario
        mc = None
        if self.draws:
            mc = {"draws": len(self.draws), "seed": self.seed, "imperfection_deg": self.imperfection_deg,
                  **self.monte_carlo,
                  "mean_spatial_error_mm": [r.mean_error_mm for r in self.draws],
                  "stable_throughout": [r.stable for r in self.draws],
                  "max_twist_deg": [r.max_twist_deg for r in self.draws],
                  "min_clearance_mm": [r.min_clearance_mm for r in self.draws],
                  "max_contact_force_mN": [r.max_contact_force_mN for r in self.draws],
                  "conditions": [r.condition.to_json() for r in self.draws]}
        scen = []
        for r, d in zip(self.scenarios, self.declared):
            scen.append({**r.to_json(points=True), "declared": d})
        return {"segments_per_link": self.segments_per_link,
                "spec": {**self.spec.to_json(), "source": self.spec_source},
                "scenarios": scen,
                "worst_scenario": {"label": worst.condition.label, "mean_spatial_error_mm": worst.mean_error_mm,
                                   "stable_throughout": worst.stable},
                "stable_in_all_scenarios": all(r.stable for r in self.scenarios),
                "monte_carlo": mc}


def evaluate(design: ChainDesign, schedule, path_points_m, spec: RobustSpec, *, draws: int | None = None,
             seed: int | None = None, imperfection_deg: float = DEFAULT_IMPERFECTION_DEG,
             declared: list[RigCondition] | None = None, spec_source: str = "", segments_per_link: int = 10,
             workers: int | None = None, progress: bool = False, contact=None, model=None) -> Robustness:
    """Replay the design under every scenario and ``draws`` Monte-Carlo draws (default
    ``spec.monte_carlo``; seed default ``spec.seed``), all in one process pool; in the
    lumen ``contact`` when given (each replay then reports its clearance and wall force)."""
    n = spec.monte_carlo if draws is None else int(draws)
    seed = spec.seed if seed is None else int(seed)
    scen = scenario_conditions(spec, imperfection_deg, seed, declared)
    mc = draw_conditions(spec, n, seed, imperfection_deg)
    results = run_conditions(design, schedule, path_points_m, [c for c, _ in scen] + mc, segments_per_link,
                             workers, progress, contact=contact, model=model)
    k = len(scen)
    return Robustness(spec, spec_source, results[:k], [d for _, d in scen], results[k:], seed,
                      float(imperfection_deg), segments_per_link, np.asarray(path_points_m, dtype=float))
