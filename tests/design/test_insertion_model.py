"""The insertion model: implicit-function derivatives against central differences of the replay."""

import numpy as np
import pytest

from mcr_opt.design.fields import Rows, Steps
from mcr_opt.design.insertion_model import InsertionModel
from mcr_opt.design.magnetization import profile_for
from mcr_opt.rig_errors import RigCondition
from design_problems import small

JACOBIAN_RTOL = 2e-4  # central differences of a replay (equilibria solved to 1e-10 torque)


CONDITIONS = [RigCondition(), RigCondition(label="errors", field_offset_T=(2e-4, -5e-4, 1e-4), gain=1.05,
                                           misalignment_rad=(0.03, -0.02), stiffness_scale=0.9),
              RigCondition(label="advance first", advance_first=True),
              RigCondition(label="base pose", base_offset_m=(1e-3, 0.0, -5e-4), base_rotation_rad=(0.01, 0.05, 0.0))]


@pytest.mark.parametrize("field", ["steps", "rows"])
@pytest.mark.parametrize("profile", ["free", "planar"])
def test_insertion_model_jacobians_match_finite_differences(tmp_path, profile, field):
    """Residuals, row eigenvalues and row jumps: implicit-function derivatives against
    central differences of the replay itself, under nominal and erring rigs."""
    problem = small(tmp_path, profile, field=field)
    prof = profile_for(problem)
    fields = Steps(problem) if field == "steps" else Rows(problem)
    model = InsertionModel(problem, prof, fields, CONDITIONS, margin=10.0)  # every eigenvalue active
    rng = np.random.default_rng(3)
    dirs = rng.normal(size=(2, 3))
    if profile == "planar":
        dirs[:, 1] = 0
    rows = np.tile([6e-3, 1e-3, 3e-3], (fields.rows, 1)) + 1e-3 * rng.normal(size=(fields.rows, 3))
    theta = np.concatenate([prof.from_directions(dirs), fields.from_row_fields(rows)])
    h = 1e-6
    for s in range(len(CONDITIONS)):
        ev = model.evaluate(theta, s, jacobian=True)
        assert ev.replay.stable_throughout
        for name in ("residuals", "eig", "jump"):
            J = getattr(ev, "J_" + name)
            J_fd = np.zeros_like(J)
            for j in range(len(theta)):
                d = np.zeros_like(theta)
                d[j] = h
                plus = getattr(model._evaluate(theta + d, CONDITIONS[s], False), name)
                minus = getattr(model._evaluate(theta - d, CONDITIONS[s], False), name)
                J_fd[:, j] = (plus - minus) / (2 * h)
            scale = max(np.max(np.abs(J_fd)), 1e-12)
            assert np.max(np.abs(J - J_fd)) < JACOBIAN_RTOL * scale, (name, CONDITIONS[s].label)
