"""The paper's residual NLP (and stage 1): a known exact answer, and the stability margin."""

from pathlib import Path

import numpy as np

from mcr_opt.design.formulations import settle
from mcr_opt.design.residual import ResidualNLP, step_diagnostics
from mcr_opt.problem_reader import load_problem
from design_problems import small

ROOT = Path(__file__).resolve().parents[2]


def test_residual_reaches_exact_equilibrium_when_one_exists(tmp_path):
    """Two links with free magnetization and a free field per step: Eq. 2 can be met
    exactly (6 equations at step 2, 3 at step 1, 12 unknowns), so the optimum is 0."""
    problem = small(tmp_path, "free", "residual")
    nlp = ResidualNLP(problem)
    rng = np.random.default_rng(0)
    best = min((nlp.solve(nlp.start(rng.random(nlp.sample_dim))) for _ in range(4)), key=lambda d: d[2])
    p, b, objective = best[:3]
    assert objective < 1e-12
    directions = nlp.profile.directions_array(p)
    step_fields = nlp.fields.row_fields(b)[problem.segments_per_link - 1::problem.segments_per_link]
    k = problem.robot.mean_bending_stiffness
    for step in step_diagnostics(problem, directions, step_fields):
        assert np.max(step["residual_Nm"]) < 1e-6 * k
    assert np.allclose(np.linalg.norm(directions, axis=1), 1.0)
    assert np.all(np.abs(step_fields) <= problem.max_field_T + 1e-12)


def test_stability_margin_makes_design_steps_stable():
    problem = settle(load_problem(ROOT / "problems" / "bile_duct.toml"))
    nlp = ResidualNLP(problem, stability_margin=0.05)
    rng = np.random.default_rng(1)
    p, b, _, success, *_ = nlp.solve(nlp.start(rng.random(nlp.sample_dim)))
    S = problem.segments_per_link
    eigs = [s["min_hessian_eig"] for s in step_diagnostics(
        problem, nlp.profile.directions_array(p), nlp.fields.row_fields(b)[S - 1::S])]
    assert success
    assert min(eigs) > 0.05 - 1e-6


def test_residual_with_gravity_reaches_the_loaded_equilibrium(tmp_path):
    """With gravity and buoyancy, stage 1 (symbolic, rank-5 lifted pivots) finds a design
    whose desired shapes are exact, stable equilibria of the numeric loaded model; the
    same design is not one without the load (the load matters at this size)."""
    from design_problems import small_text
    from mcr_opt import model as chain_model

    path = tmp_path / "gravity.toml"
    path.write_text(small_text("free", "residual", 2) + "[environment]\ngravity_m_per_s2 = [-9.81, 0, 0]\n"
                    "fluid_density_kg_per_m3 = 1000\n")
    problem = settle(load_problem(path))
    nlp = ResidualNLP(problem, stability_margin=0.05)
    assert nlp.gravity and nlp._rank == 5
    rng = np.random.default_rng(0)
    best = min((nlp.solve(nlp.start(rng.random(nlp.sample_dim))) for _ in range(3)), key=lambda d: d[2])
    p, b, objective, success = best[:4]
    assert success and objective < 1e-12
    directions = nlp.profile.directions_array(p)
    step_fields = nlp.fields.row_fields(b)[problem.segments_per_link - 1::problem.segments_per_link]
    robot = problem.robot
    k = robot.mean_bending_stiffness
    for step in step_diagnostics(problem, directions, step_fields):
        assert np.max(step["residual_Nm"]) / k < 1e-6
        assert step["min_hessian_eig"] > 0.05 - 1e-6
    # the numeric model without the load: the same design is off equilibrium
    m = robot.link_moment_Am2 * directions
    _, grad, _ = chain_model.energy_derivatives(problem.path_joint_angles_rad, robot.joint_stiffness_table, m,
                                                np.asarray(step_fields[-1]))
    assert np.max(np.abs(grad)) / k > 1e-3
