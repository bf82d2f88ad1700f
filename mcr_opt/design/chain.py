"""The replay's view of a designed robot."""

from __future__ import annotations

import numpy as np

from ..replay.contact import lumen_contact
from ..replay.chain import ChainDesign, replay


def chain_design(problem, directions, robot=None) -> ChainDesign:
    """The problem's robot (or ``robot``) with these body-frame directions (N, 3); the
    moment of each link is its M V times the direction (unit for a finished design); the
    problem's environment gives its weight (none by default)."""
    robot = robot or problem.robot
    env = getattr(problem, "environment", None)
    weight = env.weight_N_per_m(robot.diameter_m) if env is not None else np.zeros(3)
    return ChainDesign(robot.link_length_m, robot.joint_stiffness_table,
                       robot.link_moment_Am2 * np.asarray(directions, dtype=float).reshape(-1, 3),
                       problem.base_rotation, problem.base_origin_m, weight)


def lumen_replay(problem, directions, schedule, path_points_world, condition=None, segments_per_link: int = 10):
    """The replay of a design in its problem's lumen, with the wall (docs/replay.md)."""
    chain = chain_design(problem, directions)
    contact = lumen_contact(problem.lumen, path_points_world, problem.robot.diameter_m, chain.bending_EI_Nm2)
    return replay(chain, schedule, segments_per_link, path_points_world, condition=condition, contact=contact)
