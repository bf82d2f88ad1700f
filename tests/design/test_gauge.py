"""The rotation gauge of planar designs: where it exists, and that it is a symmetry."""

import numpy as np

from mcr_opt import model
from mcr_opt.design.fields import Steps
from mcr_opt.design.gauge import RotationGauge
from mcr_opt.design.magnetization import profile_for
from design_problems import small


def test_planar_path_has_the_gauge_and_turning_keeps_the_planar_torques(tmp_path):
    problem = small(tmp_path)  # a bend about y
    profile, fields = profile_for(problem), Steps(problem)
    gauge = RotationGauge.of(problem, profile, fields)
    assert gauge is not None and gauge.axis == 1
    assert gauge.component == 3 * (profile.n - 1)  # the tip link's x component
    # turning every direction about body y and the field about base y by the same angle
    # leaves the in-plane torques at the planar desired shape unchanged
    q = problem.path_joint_angles_rad
    rng = np.random.default_rng(2)
    u = rng.normal(size=(2, 3))
    u[:, 1] = 0.0
    B = np.array([0.01, 0.0, 0.004])
    k = problem.robot.joint_stiffness_table
    turn = model.rot(1, 0.7)
    g0 = model.energy_gradient(q, k, u * 1e-3, B)[1]
    g1 = model.energy_gradient(q, k, (u @ turn.T) * 1e-3, turn @ B)[1]
    np.testing.assert_allclose(g1, g0, atol=1e-15)


def test_no_gauge_where_the_path_leaves_the_plane_or_the_profile_cannot_turn(tmp_path):
    problem = small(tmp_path)
    spatial = problem.__class__(**{**problem.__dict__, "path_joint_angles_rad": np.radians([[0, 0, 0], [10, 40, 0]])})
    assert RotationGauge.of(spatial, profile_for(spatial), Steps(spatial)) is None
    tip = small(tmp_path, profile="tip_driven")
    assert RotationGauge.of(tip, profile_for(tip), Steps(tip)) is None
