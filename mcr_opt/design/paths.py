"""The desired path: link points of the planned chain (its arc-length polyline: :func:`mcr_opt.model.polyline_point`)."""

from __future__ import annotations

import numpy as np

from .. import model
from ..problem import Problem


def path_points_base(problem: Problem) -> np.ndarray:
    """Origin and every link end of the desired chain, base frame, (N+1, 3) [m]."""
    return model.chain_points(problem.path_joint_angles_rad, problem.robot.link_length_m)


def path_points_world(problem: Problem) -> np.ndarray:
    return problem.base_origin_m + path_points_base(problem) @ problem.base_rotation.T
