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

from .errors import InputError
from .problem import Problem
from .problem_reader import load_problem as _load_problem
from .simulation import Simulation, load_simulation
from .solution import Solution, load_solution

__all__ = ["load_problem", "solve", "simulate", "load_solution", "load_simulation", "InputError"]


def load_problem(path, **overrides) -> Problem:
    """Read, check and resolve a problem file (docs/file-formats.md); ``overrides``
    (``formulation``, ``starts``, ``seed``, ``workers``, ``max_evaluations``,
    ``field_parametrization``) replace the file's ``[solver]`` / ``[field]`` values."""
    known = {"formulation", "starts", "seed", "workers", "max_evaluations", "field_parametrization"}
    for key in overrides:
        if key not in known:
            raise InputError(str(path), key, f"unknown override; one of {', '.join(sorted(known))}")
    return _load_problem(path, overrides)


def solve(problem: Problem, *, starts: int | None = None, workers: int | None = None, seed: int | None = None,
          robust: bool = True, retract: bool = False, progress=False) -> Solution:
    """Design ``problem`` and return its :class:`~mcr_opt.solution.Solution` (what
    ``mcr-opt solve`` writes as solution.json); ``starts``, ``workers`` and ``seed``
    override the problem's ``[solver]``, checked as the command-line flags are."""
    changes = {k: v for k, v in (("starts", starts), ("workers", workers), ("seed", seed)) if v is not None}
    if changes:
        problem = problem.replace(**changes)
    from .design.outcome import design_problem

    return design_problem(problem, robust=robust, retract=retract, progress=progress).solution


def simulate(solution: Solution, **options) -> Simulation:
    """Replay ``solution`` (``mcr-opt simulate``): the keywords are the command's flags
    with underscores (``segments_per_link=10``, ``stiffness_scale=0.9``,
    ``field_offset_mT=(0, 1, 0)``, ``wall="rigid"``, ``environment="none"``, ...), with
    the same defaults and checks; an unknown keyword is an InputError."""
    from .replay.request import simulate_solution

    return simulate_solution(solution, **options)
