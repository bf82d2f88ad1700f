"""Magnetization profiles: the unit directions and their Jacobian."""

import numpy as np
import pytest

from mcr_opt.design.magnetization import profile_for
from design_problems import small


@pytest.mark.parametrize("profile", ["free", "planar"])
def test_unit_directions_jacobian_matches_finite_differences(tmp_path, profile):
    prof = profile_for(small(tmp_path, profile))
    p = np.random.default_rng(2).normal(size=prof.n_vars)
    u, J = prof.unit_directions(p)
    assert np.allclose(np.linalg.norm(u, axis=1), 1.0)
    h = 1e-7
    for k in range(prof.n_vars):
        d = np.zeros_like(p)
        d[k] = h
        fd = (prof.unit_directions(p + d)[0] - prof.unit_directions(p - d)[0]) / (2 * h)
        np.testing.assert_allclose(J[:, :, k], fd, atol=1e-7)
