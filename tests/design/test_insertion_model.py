"""The insertion model: implicit-function derivatives against central differences of the replay."""

import numpy as np
import pytest

from mcr_opt.design.fields import Rows, Steps
from mcr_opt.design.insertion_model import InsertionModel
from mcr_opt.design.magnetization import profile_for
from mcr_opt.rig_conditions import RigCondition
from design_problems import small

JACOBIAN_RTOL = 2e-4  # central differences of a replay (equilibria solved to 1e-10 torque)


CONDITIONS = [RigCondition(), RigCondition(label="errors", field_offset_T=(2e-4, -5e-4, 1e-4), gain=1.05,
                                           misalignment_rad=(0.03, -0.02), stiffness_scale=0.9),
              RigCondition(label="advance first", advance_first=True),
              RigCondition(label="base pose", base_offset_m=(1e-3, 0.0, -5e-4), base_rotation_rad=(0.01, 0.05, 0.0)),
              RigCondition(label="as built", magnetization_turn_rad=0.08, magnetization_scale=0.1, magnetization_seed=3)]


@pytest.mark.parametrize("field", ["steps", "rows"])
@pytest.mark.parametrize("profile", ["free", "planar"])
def test_insertion_model_jacobians_match_finite_differences(tmp_path, profile, field):
    """Residuals, row softness (the stability's spectral penalty) and per-joint row jumps: implicit-function derivatives against
    central differences of the replay itself, under nominal and erring rigs."""
    problem = small(tmp_path, profile, field=field)
    prof = profile_for(problem)
    fields = Steps(problem) if field == "steps" else Rows(problem)
    model = InsertionModel(problem, prof, fields, CONDITIONS, margin=10.0)
    rng = np.random.default_rng(3)
    dirs = rng.normal(size=(2, 3))
    if profile == "planar":
        dirs[:, 1] = 0
    rows = np.tile([6e-3, 1e-3, 3e-3], (fields.rows, 1)) + 1e-3 * rng.normal(size=(fields.rows, 3))
    theta = np.concatenate([prof.from_directions(dirs), fields.from_row_fields(rows)])
    _check_jacobians(model, theta, CONDITIONS)


def _check_jacobians(model, theta, conditions):
    """Every Jacobian of ``model`` at theta against central differences of the replay."""
    h = 1e-6
    for s in range(len(conditions)):
        ev = model.evaluate(theta, s, jacobian=True)
        assert ev.replay.stable_throughout
        for name in ("residuals", "softness", "jump"):
            J = getattr(ev, "J_" + name)
            J_fd = np.zeros_like(J)
            for j in range(len(theta)):
                d = np.zeros_like(theta)
                d[j] = h
                plus = getattr(model._evaluate(theta + d, conditions[s], False), name)
                minus = getattr(model._evaluate(theta - d, conditions[s], False), name)
                J_fd[:, j] = (plus - minus) / (2 * h)
            scale = max(np.max(np.abs(J_fd)), 1e-12)
            assert np.max(np.abs(J - J_fd)) < JACOBIAN_RTOL * scale, (name, conditions[s].label)


@pytest.mark.parametrize("gravity", [[-9.81, 0.0, 0.0], [2.0, -3.0, 9.0]])
def test_insertion_model_jacobians_with_gravity(tmp_path, gravity):
    """With gravity and buoyancy (in and out of the bending plane), the same check: the
    load depends on no design variable but changes every equilibrium and its Hessian."""
    from design_problems import small_text
    from mcr_opt.design.formulations import settle
    from mcr_opt.problem_reader import load_problem

    path = tmp_path / "gravity.toml"
    path.write_text(small_text("free", "insertion", 2) + "[environment]\n"
                    f"gravity_m_per_s2 = {gravity}\nfluid_density_kg_per_m3 = 1000\n")
    problem = settle(load_problem(path))
    assert problem.environment.active
    prof, fields = profile_for(problem), Steps(problem)
    conditions = CONDITIONS[:1] + CONDITIONS[3:4]  # nominal, and a base pose (the load turns with the base)
    model = InsertionModel(problem, prof, fields, conditions, margin=10.0)
    assert model.gravity
    rng = np.random.default_rng(5)
    rows = np.tile([6e-3, 1e-3, 3e-3], (fields.rows, 1)) + 1e-3 * rng.normal(size=(fields.rows, 3))
    theta = np.concatenate([prof.from_directions(rng.normal(size=(2, 3))), fields.from_row_fields(rows)])
    _check_jacobians(model, theta, conditions)
    # and gravity does change the replay (the test is not of a load that does nothing)
    plain = InsertionModel(settle(load_problem(tmp_path / _write_plain(tmp_path))), prof, fields, conditions[:1])
    assert np.max(np.abs(plain.evaluate(theta).residuals - model.evaluate(theta).residuals)) > 0.1  # mm


def _write_plain(tmp_path):
    from design_problems import small_text

    (tmp_path / "plain.toml").write_text(small_text("free", "insertion", 2))
    return "plain.toml"
