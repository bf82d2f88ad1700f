"""A problem for the robot as built (``mcr-opt solve --as-built``, docs/as_built.md): the
identified moments replace the design's magnetization (the robot is built; only the
fields are free), and the design is made robust to what identification left uncertain
of them, beside the declared rig errors."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .document import load_as_built

# The fabrication classes of the identified uncertainty: each link's direction and moment
# within this many of its 1-sigma (a box holding about 95 % of each parameter alone)
UNCERTAINTY_SIGMAS = 2.0
# below these the identified robot is taken as exact (a class of zero size is no class)
MIN_TURN_DEG, MIN_SCALE = 0.01, 1e-4


def for_the_robot_as_built(problem, path):
    """``problem`` with the ASBUILT file's moments (profile ``as_built``) and its
    uncertainty as the fabrication classes of its robust spec (when it has one)."""
    built = load_as_built(path, n_links=problem.robot.n_links)
    ratio = built.magnetization_Am2 / problem.robot.link_moment_Am2
    robust = problem.robust
    if robust is not None:
        from ..rig_conditions import MagnetizationScale, MagnetizationTurn

        turn = UNCERTAINTY_SIGMAS * float(np.max(built.magnetization_sigma_deg))
        scale = UNCERTAINTY_SIGMAS * float(np.max(built.moment_scale_sigma))
        kept = tuple(c for c in robust.classes if c.key not in (MagnetizationTurn.key, MagnetizationScale.key))
        added = ((MagnetizationTurn(min(turn, MagnetizationTurn.max_size)),) if turn >= MIN_TURN_DEG else ()) + (
            (MagnetizationScale(min(scale, MagnetizationScale.max_size)),) if scale >= MIN_SCALE else ())
        robust = replace(robust, classes=kept + added)
    return problem.replace(profile="as_built", fixed_directions=ratio, robust=robust,
                           description=(problem.description + f" (for the robot as built: {path})").strip())
