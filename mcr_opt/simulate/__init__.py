"""The quasi-static replay (docs/conventions.md): the robot that the rig will really produce."""

from .replay import ChainDesign, Frame, ReplayResult, equilibrium, replay  # noqa: F401
