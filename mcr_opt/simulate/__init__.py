"""The quasi-static replay (docs/conventions.md): the robot that the rig will really produce."""

from .replay import ChainDesign, Frame, ReplayResult, equilibrium, replay  # noqa: F401

import sys as _sys
import types as _types


class _Callable(_types.ModuleType):
    """``mcr_opt.simulate(solution, **options)`` is the API's replay (docs/python-api.md):
    this package shares the name, and Python binds a package over a name of its parent,
    so the package itself answers the call."""

    def __call__(self, solution, **options):
        from .command import simulate_solution

        return simulate_solution(solution, **options)


_sys.modules[__name__].__class__ = _Callable
