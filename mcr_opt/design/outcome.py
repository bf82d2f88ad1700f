"""A whole design of a problem, as ``mcr-opt solve`` makes it and ``mcr_opt.solve`` returns it:
the multistart, the replay check, the short robustness report, optionally the
retraction, and the solution document read back by the one solution reader."""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from dataclasses import dataclass

from ..fileio import json_text
from ..problem import Problem
from ..solution import Solution, solution_from_document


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
    if hasattr(progress, "update"):
        return progress  # the caller's own (a LineProgress on some stream, say)
    if progress == "auto" and not sys.stderr.isatty():
        return LineProgress(problem.starts or 1, f"{problem.name} [{problem.formulation}]")
    return True


def design_problem(problem: Problem, *, robust: bool = True, retract: bool = False, progress="auto",
           flags: dict | None = None) -> Designed:
    """Design ``problem`` (``mcr-opt solve`` without the files): multistart, replay check,
    the short robustness report, optionally the retraction. ``progress``: True (a bar),
    False, or "auto" (a bar on a terminal, one line per start otherwise). Raises
    :class:`~mcr_opt.design.multistart.Stopped` on SIGTERM / SIGHUP."""
    from ..robustness.report import short_report
    from ..solution import build_solution
    from .chain import chain_design, lumen_replay
    from .formulations import settle
    from .multistart import multistart
    from .paths import path_points_world
    from .report import design_object, design_steps, ramp_comparison, ramp_table, table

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
        from .retraction import design_retraction, retraction_table

        extra["retraction"] = design_retraction(problem, best.directions, best.schedule)
        text += "\n" + retraction_table(extra["retraction"])
    # with a lumen, the metrics of the replay in it (with its wall), as `simulate` replays the file
    in_lumen = (lumen_replay(problem, best.directions, best.schedule, path_points)
                if problem.lumen is not None else None)
    doc = build_solution(problem, best, results, seconds, steps, path_points, extra, in_lumen)
    # the document as it will be on disk (plain lists and numbers), read by the one reader
    doc = json.loads(json_text(doc, "solution.json"))
    return Designed(solution_from_document(doc, "solution.json"), text, best, problem)
