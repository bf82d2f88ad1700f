"""The shipped duct centerlines give back the named problems' joint angles (issue 3)."""

from pathlib import Path

import numpy as np
import pytest

from mcr_opt.planning import plan_from_csv
from mcr_opt.robot import Robot

PATHS = Path(__file__).resolve().parents[2] / "problems" / "paths"
NAMED_DEG = {"bile_duct": [0, 30, 50, 60, 40], "pancreatic_duct": [0, -20, -40, -30, -10]}
TOLERANCE_DEG = 1.0
K = Robot(5, 0.01, 2e-3, 1e-3, 1e5, (500e3, 500e3, 10000e3)).joint_stiffness


@pytest.mark.parametrize("name", sorted(NAMED_DEG))
def test_shipped_centerline_reproduces_named_angles(name):
    result = plan_from_csv(PATHS / f"{name}.csv", 5, 0.01, K)
    target = np.zeros((5, 3))
    target[:, 1] = NAMED_DEG[name]
    assert np.abs(result.joint_angles_deg - target).max() < TOLERANCE_DEG
    assert np.abs(result.joint_angles_deg[:, [0, 2]]).max() < 1e-6  # planar: no twist
    rep = result.report()
    assert rep["n_points"] >= 300 and rep["centerline"].endswith(f"{name}.csv")
    assert result.time_s > 0  # the report's own timing is there (speed is measured in benchmarks/)
