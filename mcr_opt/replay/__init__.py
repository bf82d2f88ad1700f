"""The quasi-static replay (docs/conventions.md): the robot that the rig will really produce.

The library's replay of a solution is :func:`mcr_opt.simulate` (:mod:`mcr_opt.replay.request`);
``mcr-opt simulate`` (:mod:`mcr_opt.replay.command`) parses its flags and calls it.
"""

from .chain import ChainDesign, Frame, ReplayResult, equilibrium, replay  # noqa: F401
