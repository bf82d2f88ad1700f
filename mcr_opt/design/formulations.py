"""The registry of design formulations, and the design's defaults for a problem.

``[solver] formulation`` (and ``solve --formulation``) name one of :data:`FORMULATIONS`;
``[field] parametrization`` (``--field``) one of
:data:`mcr_opt.design.fields.FIELD_PARAMETRIZATIONS`. The problem reader leaves unset
names as None; :func:`settle` fills in the defaults and refuses unknown names, naming
the key, before anything is built.
"""

from __future__ import annotations

import dataclasses

from ..errors import InputError
from .fields import DEFAULT_FIELD_PARAMETRIZATION, SELECTABLE
from .formulation_base import Formulation
from .magnetization import profile_class
from .insertion import InsertionFormulation
from .least_squares import LeastSquaresFormulation
from .residual import ResidualFormulation

FORMULATIONS: dict[str, type[Formulation]] = {
    c.name: c for c in (InsertionFormulation, ResidualFormulation, LeastSquaresFormulation)}
DEFAULT_FORMULATION = InsertionFormulation.name


def settle(problem, flags: dict | None = None):
    """The problem with the design's defaults filled in and every name checked.

    ``flags`` maps a Problem field to the command-line flag that set it, so an error names
    the flag rather than the file key.
    """
    flags = flags or {}
    profile_class(problem)  # the profile's name and keys
    name = problem.formulation or DEFAULT_FORMULATION
    if name not in FORMULATIONS:
        raise InputError(*_where(problem, flags, "formulation", "solver.formulation"),
                         f"must be one of {', '.join(FORMULATIONS)}; got {name!r}")
    cls = FORMULATIONS[name]
    field = problem.field_parametrization or DEFAULT_FIELD_PARAMETRIZATION
    choices = cls.field_parametrizations or SELECTABLE
    if field not in choices:
        raise InputError(*_where(problem, flags, "field_parametrization", "field.parametrization"),
                         f"must be one of {', '.join(choices)}" + (f" with formulation {name!r}" if cls.field_parametrizations
                                                                   else "") + f"; got {field!r}")
    return dataclasses.replace(problem, formulation=name, field_parametrization=field,
                               starts=problem.starts or cls.default_starts,
                               max_evaluations=problem.max_evaluations or cls.default_budget)


def formulation_for(problem, conditions=None) -> Formulation:
    """Build the problem's formulation (designed against ``conditions``, default nominal)."""
    return FORMULATIONS[problem.formulation](problem, conditions)


def _where(problem, flags, field, key):
    return (flags[field], None) if field in flags else (problem.file, key)
