"""The interface every design formulation implements (the registry that names them is :mod:`.formulations`).

A formulation is built once per problem shape (in each worker process of the multistart)
and solved from many starts:

    form = formulation_for(problem, conditions)  # the problem's [solver] formulation
    start = form.start(unit_sample)              # a point in [0, 1)^form.sample_dim
    result = form.solve(start)                   # a nominal DesignResult (= form.resume(form.probe(start)))
    result = form.robustify(result)              # designed against the rig conditions

``DesignResult.converged`` is the solver's own success flag (a bool, never a parsed
message). The multistart replays every result and chooses by replay; a formulation does
not choose. Adding a formulation means adding one subclass in one file and naming it in
:data:`FORMULATIONS` (``mcr_opt/design/formulations.py``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np


DROPPED = "Dropped_Behind_Best"  # the status of a start the multistart dropped after its probe


@dataclass
class DesignResult:
    """What one start produced: a magnetization and the rig's schedule."""

    directions: np.ndarray  # (N, 3) body-frame unit vectors
    schedule: list  # [(insertion_m, commanded field_T world)], one row per increment
    converged: bool
    status: str  # the solver's own words, for the report
    objective: float
    iterations: int
    info: dict = field(default_factory=dict)  # formulation-specific extras (robust worst case...)
    variables: np.ndarray | None = None  # the formulation's own variables, to continue from


class Formulation(ABC):
    """Build once per problem, solve from many starts."""

    name: str = ""
    solver: str = ""  # which solver produced the schedule (solution.json ``design.solver``)
    default_starts: int = 8
    default_budget: int = 0  # [solver] max_evaluations when unset: iterations or evaluations per start
    # a probed start whose objective is more than this times the best probe's is dropped
    # (None: never; a formulation whose probe is its whole solve has nothing to save)
    drop_ratio: float | None = None
    field_parametrizations: tuple[str, ...] | None = None  # the ones it can design (None: every selectable one)

    def __init__(self, problem):
        self.problem = problem

    @property
    @abstractmethod
    def sample_dim(self) -> int:
        """Dimension of the unit-cube samples that :meth:`start` takes."""

    @abstractmethod
    def start(self, unit_sample: np.ndarray):
        """A start from a uniform sample in [0, 1)^sample_dim (seeded by the multistart)."""

    @abstractmethod
    def solve(self, start) -> DesignResult:
        """Solve from one start."""

    def probe(self, start) -> DesignResult:
        """The first part of a solve from one start, enough to compare it with the others
        (the multistart drops those far behind the best, :meth:`resume` finishes the rest).
        Default: the whole solve."""
        return self.solve(start)

    def resume(self, result: DesignResult) -> DesignResult:
        """Finish a probed start. Default: a probe is the whole solve."""
        return result

    def robustify(self, result: DesignResult) -> DesignResult:
        """Continue a nominal design against the rig conditions it was built with.

        The multistart calls this on its best nominal starts only (a robust solve costs a
        multiple of a nominal one). The default designs nominal only: the result as is.
        """
        return result
