"""Design formulations: exact Jacobians, known answers, determinism, named problems end to end."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mcr_opt.cli import main
from mcr_opt.design.continuation import ContinuationDesign
from mcr_opt.design.multistart import multistart
from mcr_opt.design.residual import ResidualNLP, step_diagnostics
from mcr_opt.problem_files import load_problem
from problem_text import braided_problem

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = sorted((ROOT / "problems").glob("*.toml"))

def _small_text(profile, formulation, starts):
    return braided_problem("small", [(0, 0, 0), (0, 40, 0)], increment_mm=5,
                           tail=f'[magnetization]\nprofile = "{profile}"\n'
                                f'[solver]\nformulation = "{formulation}"\nstarts = {starts}\n')


JACOBIAN_RTOL = 2e-4  # central differences of a replay (equilibria solved to 1e-10 torque)


def _small(tmp_path, profile="free", formulation="continuation", starts=2):
    path = tmp_path / f"{profile}_{formulation}.toml"
    path.write_text(_small_text(profile, formulation, starts))
    return load_problem(path)


@pytest.mark.parametrize("profile", ["free", "planar"])
def test_continuation_jacobian_matches_finite_differences(tmp_path, profile):
    problem = _small(tmp_path, profile)
    design = ContinuationDesign(problem)
    rng = np.random.default_rng(3)
    dirs = rng.normal(size=(2, 3))
    if profile == "planar":
        dirs[:, 1] = 0
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    fields = np.tile([4e-3, 0.0, 2e-3], (design.rows, 1)) + 1e-3 * rng.normal(size=(design.rows, 3))
    theta = design.theta_from(dirs, fields)
    res, J, result = design.evaluate(theta)
    assert result.stable_throughout
    h = 1e-6
    J_fd = np.zeros_like(J)
    for j in range(len(theta)):
        tp, tm = theta.copy(), theta.copy()
        tp[j] += h
        tm[j] -= h
        J_fd[:, j] = (design.evaluate(tp)[0] - design.evaluate(tm)[0]) / (2 * h)
    scale = np.max(np.abs(J_fd))
    assert np.max(np.abs(J - J_fd)) < JACOBIAN_RTOL * scale


def test_residual_reaches_exact_equilibrium_when_one_exists(tmp_path):
    """Two links with free magnetization and a free field per step: Eq. 2 can be met
    exactly (6 equations at step 2, 3 at step 1, 12 unknowns), so the optimum is 0."""
    problem = _small(tmp_path, "free", "residual")
    nlp = ResidualNLP(problem)
    rng = np.random.default_rng(0)
    best = min((nlp.solve(nlp.start(rng.random(nlp.sample_dim))) for _ in range(4)), key=lambda d: d.objective)
    assert best.objective < 1e-12
    diag = step_diagnostics(problem, best.directions, best.step_fields_T)
    k = problem.robot.mean_bending_stiffness
    for step in diag:
        assert np.max(step["residual_Nm"]) < 1e-6 * k
    assert np.allclose(np.linalg.norm(best.directions, axis=1), 1.0)
    assert np.all(np.abs(best.step_fields_T) <= problem.max_field_T + 1e-12)


def test_stability_margin_makes_design_steps_stable(tmp_path):
    problem = load_problem(ROOT / "problems" / "bile_duct.toml")
    nlp = ResidualNLP(problem, stability_margin=0.05)
    rng = np.random.default_rng(1)
    d = nlp.solve(nlp.start(rng.random(nlp.sample_dim)))
    eigs = [s["min_hessian_eig"] for s in step_diagnostics(problem, d.directions, d.step_fields_T)]
    assert d.success
    assert min(eigs) > 0.05 - 1e-6


def test_same_seed_same_answer_any_worker_count(tmp_path):
    problem = _small(tmp_path, "free", "residual", starts=4)
    a, ra, _ = multistart(replace(problem, workers=1), progress=False)
    b, rb, _ = multistart(replace(problem, workers=2), progress=False)
    assert a.index == b.index
    np.testing.assert_array_equal(a.directions, b.directions)
    assert [r.objective for r in ra] == [r.objective for r in rb]
    c, _, _ = multistart(replace(problem, seed=7, workers=1), progress=False)
    assert not np.array_equal(a.directions, c.directions)


def test_continuation_improves_on_its_start(tmp_path):
    problem = _small(tmp_path, "free", "continuation", starts=1)
    best, _, _ = multistart(replace(problem, workers=1, max_evaluations=30), progress=False)
    stage1 = replace(problem, formulation="residual", workers=1)
    base, _, _ = multistart(stage1, progress=False)
    assert best.replay.mean_spatial_error_mm <= base.replay.mean_spatial_error_mm + 1e-9


REQUIRED = {
    "top": ["format", "version", "problem", "formulation", "base_frame", "robot", "path", "steps",
            "schedule", "metrics"],
    "robot": ["n_links", "link_length_m", "joint_stiffness_Nm_per_rad", "magnetization_Am2"],
    "step": ["inserted_links", "field_T", "joint_angles_desired_rad", "residual_Nm", "min_hessian_eig"],
    "metrics": ["mean_spatial_error_mm", "step_mean_error_mm", "max_twist_deg", "stable_throughout",
                "solve_time_s", "starts", "starts_converged"],
}


@pytest.mark.parametrize("problem_file", PROBLEMS, ids=[p.stem for p in PROBLEMS])
def test_named_problem_solves_end_to_end(tmp_path, capsys, problem_file):
    out = tmp_path / "out"
    code = main(["solve", str(problem_file), "-o", str(out), "--starts", "2", "--max-evaluations", "6",
                 "--no-progress"])
    printed = capsys.readouterr().out
    assert code == 0
    assert "mean error" in printed and "stable throughout" in printed
    sol = json.loads((out / "solution.json").read_text())
    for key in REQUIRED["top"]:
        assert key in sol
    for key in REQUIRED["robot"]:
        assert key in sol["robot"]
    for key in REQUIRED["metrics"]:
        assert key in sol["metrics"]
    problem = load_problem(problem_file)
    n = problem.robot.n_links
    assert sol["format"] == "mcr-opt/solution" and sol["version"] == 1
    assert len(sol["robot"]["magnetization_Am2"]) == n
    assert len(sol["path"]["link_points_m"]) == n + 1
    assert len(sol["steps"]) == len(problem.design_step_list)
    for step in sol["steps"]:
        for key in REQUIRED["step"]:
            assert key in step
    rows = sol["schedule"]
    assert len(rows) == n * problem.segments_per_link
    assert abs(rows[-1]["insertion_m"] - problem.robot.length_m) < 1e-12
    assert max(abs(c) for r in rows for c in r["field_T"]) <= problem.max_field_T + 1e-12
    for fig in ("shapes.png", "magnetization.png", "fields.png"):
        assert (out / fig).stat().st_size > 1000
    # an independent replay of the written schedule (a fresh process-level path: the file)
    sim = tmp_path / "sim.json"
    assert main(["simulate", str(out / "solution.json"), "-o", str(sim)]) == 0
    simdoc = json.loads(sim.read_text())
    assert simdoc["format"] == "mcr-opt/simulation" and simdoc["segments_per_link"] == 10
    assert len(simdoc["frames"]) == len(rows)
    assert abs(simdoc["metrics"]["mean_spatial_error_mm"] - sol["metrics"]["mean_spatial_error_mm"]) < 0.5
    if problem.report is not None:
        ramp = sol["ramp_report"]
        assert len(ramp["materials"]) == 1 + len(problem.report.compare_moduli_Pa)
        assert (out / "ramp.png").exists()
        assert all(len(m["tip_bend_deg"]) == problem.report.ramp_rows for m in ramp["materials"])
