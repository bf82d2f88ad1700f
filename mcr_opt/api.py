"""The toolkit as a library (docs/python-api.md): what each command does, callable from a
script or a notebook, with the same checks.

>>> import mcr_opt
>>> problem = mcr_opt.load_problem("problems/bile_duct.toml")
>>> problem = problem.replace(robot=problem.robot.replace(moduli_kPa=(500, 500, 5000)))
>>> solution = mcr_opt.solve(problem, starts=4, workers=2)
>>> sim = mcr_opt.simulate(solution, stiffness_scale=0.9)
>>> solution.save("out/solution.json"); sim.metrics["mean_spatial_error_mm"]

Problems, solutions and simulations are frozen dataclasses; ``replace`` makes a checked
copy. Bad input raises :class:`mcr_opt.InputError` naming the file (or ``<in code>``)
and the key; the commands (``mcr-opt solve``, ``simulate``) are thin layers over this.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from dataclasses import dataclass

from .errors import InputError
from .fileio import json_text
from .problem import Problem
from .problem_files import load_problem as _load_problem
from .simulation import Simulation
from .solution import Solution, load_solution, solution_from_document

__all__ = ["load_problem", "solve", "design", "simulate", "load_solution", "Designed"]


def load_problem(path, **overrides) -> Problem:
    """Read, check and resolve a problem file (docs/file-formats.md); ``overrides``
    (``formulation``, ``starts``, ``seed``, ``workers``, ``max_evaluations``,
    ``field_parametrization``) replace the file's ``[solver]`` / ``[field]`` values."""
    known = {"formulation", "starts", "seed", "workers", "max_evaluations", "field_parametrization"}
    for key in overrides:
        if key not in known:
            raise InputError(str(path), key, f"unknown override; one of {', '.join(sorted(known))}")
    return _load_problem(path, overrides)


@dataclass(frozen=True)
class Designed:
    """A solve's whole outcome: the solution, the printed report, and the chosen start
    (its replay draws the figures)."""

    solution: Solution
    report: str
    best: object  # mcr_opt.design.multistart.StartResult
    problem: Problem


class LineProgress:
    """Progress for a log file: one line per finished start on ``stream`` (a terminal gets
    tqdm's bar instead). Has the few methods of a tqdm bar that the multistart calls."""

    def __init__(self, total: int, desc: str, stream=None):
        self.total, self.n, self.desc, self.postfix = total, 0, desc, ""
        self.stream = stream or sys.stderr
        self.t0 = time.perf_counter()

    def set_description(self, desc: str) -> None:
        self.desc = desc

    def set_postfix_str(self, text: str) -> None:
        self.postfix = text

    def update(self, n: int = 1) -> None:
        self.n += n
        elapsed = time.perf_counter() - self.t0
        print(f"{self.desc}: start {self.n}/{self.total} done, {self.postfix}, {elapsed:.0f} s",
              file=self.stream, flush=True)

    def close(self) -> None:
        pass


def _progress(problem: Problem, progress):
    """The multistart's progress: a tqdm bar on a terminal, lines otherwise, or none."""
    if not progress:
        return False
    if progress == "auto" and not sys.stderr.isatty():
        return LineProgress(problem.starts or 1, f"{problem.name} [{problem.formulation}]")
    return True


def design(problem: Problem, *, robust: bool = True, retract: bool = False, progress="auto",
           flags: dict | None = None) -> Designed:
    """Design ``problem`` (``mcr-opt solve`` without the files): multistart, replay check,
    the short robustness report, optionally the retraction. ``progress``: True (a bar),
    False, or "auto" (a bar on a terminal, one line per start otherwise). Raises
    :class:`~mcr_opt.design.multistart.Stopped` on SIGTERM / SIGHUP."""
    from .design.chain import chain_design, lumen_replay
    from .design.formulations import settle
    from .design.multistart import multistart
    from .design.paths import path_points_world
    from .design.report import design_object, design_steps, ramp_comparison, ramp_table, table
    from .robustness.report import short_report
    from .solution import build_solution

    problem = settle(problem, flags)
    if not robust:
        problem = dataclasses.replace(problem, robust=None)
    best, results, seconds = multistart(problem, progress=_progress(problem, progress))
    path_points = path_points_world(problem)
    steps = design_steps(problem, best.directions, best.schedule)
    text = table(problem, steps, best, results, seconds)
    # the short robustness check after every design: the declared scenarios (or the
    # default rig errors), one replay each; `mcr-opt robustness` adds the Monte-Carlo
    robust_summary, robust_text = short_report(chain_design(problem, best.directions), best.schedule,
                                               path_points, problem.robust, draws=0)
    text += "\n" + robust_text
    extra = {"design": design_object(problem, best, results, robust_summary)}
    if problem.report is not None:
        extra["ramp_report"] = ramp_comparison(problem, best.directions)
        text += "\n" + ramp_table(extra["ramp_report"])
    if problem.planning_report is not None:
        extra["planning"] = problem.planning_report
    if retract:
        from .design.retraction import design_retraction, retraction_table

        extra["retraction"] = design_retraction(problem, best.directions, best.schedule)
        text += "\n" + retraction_table(extra["retraction"])
    # with a lumen, the metrics of the replay in it (with its wall), as `simulate` replays the file
    in_lumen = (lumen_replay(problem, best.directions, best.schedule, path_points)
                if problem.lumen is not None else None)
    doc = build_solution(problem, best, results, seconds, steps, path_points, extra, in_lumen)
    # the document as it will be on disk (plain lists and numbers), read by the one reader
    doc = json.loads(json_text(doc, "solution.json"))
    return Designed(solution_from_document(doc, "solution.json"), text, best, problem)


def solve(problem: Problem, *, starts: int | None = None, workers: int | None = None, seed: int | None = None,
          robust: bool = True, retract: bool = False, progress=False) -> Solution:
    """Design ``problem`` and return its :class:`~mcr_opt.solution.Solution` (what
    ``mcr-opt solve`` writes as solution.json); ``starts``, ``workers`` and ``seed``
    override the problem's ``[solver]``, checked as the command-line flags are."""
    changes = {k: v for k, v in (("starts", starts), ("workers", workers), ("seed", seed)) if v is not None}
    if changes:
        problem = problem.replace(**changes)
    return design(problem, robust=robust, retract=retract, progress=progress).solution


def simulate(solution: Solution, **options) -> Simulation:
    """Replay ``solution`` (``mcr-opt simulate``): the keywords are the command's flags
    with underscores (``segments_per_link=10``, ``stiffness_scale=0.9``,
    ``field_offset_mT=(0, 1, 0)``, ``wall="rigid"``, ``environment="none"``, ...), with
    the same defaults and checks; an unknown keyword is an InputError."""
    from .simulate import command

    if not isinstance(solution, Solution):
        raise InputError("simulate", "solution", f"must be a Solution (mcr_opt.load_solution), "
                         f"got {type(solution).__name__}")
    parser = argparse.ArgumentParser(add_help=False)
    command.add_arguments(parser)
    args = parser.parse_args([solution.file or "solution.json", "-o", "-"])
    reserved = {"solution", "out", "figure", "retract"}
    for key, value in options.items():
        if key in reserved or not hasattr(args, key):
            known = sorted(k for k in vars(args) if k not in reserved)
            raise InputError("simulate", key, f"unknown option; one of {', '.join(known)}")
        setattr(args, key, value)
    doc = command.simulate_document(solution, args)[0]
    return Simulation.from_document(json.loads(json_text(doc, "simulation")), "")
