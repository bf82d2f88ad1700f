"""Formulations end to end: they improve on their start, robust designs, the registry's errors,
the named problems solved by the command, the robust objectives."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mcr_opt.cli import main
from mcr_opt.design.formulations import formulation_for, settle
from mcr_opt.design.insertion import InsertionFormulation
from mcr_opt.design.multistart import multistart
from mcr_opt.problem_reader import load_problem
from mcr_opt.rig_conditions import RigCondition
from design_problems import small, small_text

ROOT = Path(__file__).resolve().parents[2]
PROBLEMS = sorted((ROOT / "problems").glob("*.toml"))


@pytest.mark.parametrize("formulation", ["insertion", "least_squares"])
def test_insertion_design_improves_on_its_start(tmp_path, formulation):
    """The whole-insertion design ends no worse (replayed) than the stage-1 design it
    starts from, stays within the coil limit and keeps the field change per row."""
    problem = replace(small(tmp_path, "free", formulation, starts=1), workers=1, max_evaluations=20)
    form = formulation_for(problem)
    start = form.start(np.random.default_rng(0).random(form.sample_dim))
    p, b, *_ = form.stage1.solve(start)
    from mcr_opt.design.chain import chain_design
    from mcr_opt.design.paths import path_points_world
    from mcr_opt.replay.chain import replay

    path = path_points_world(problem)
    base = replay(chain_design(problem, form.profile.unit_directions(p)[0]), form.stage1.fields.schedule(b), 2, path)
    result = form.solve(start)
    after = replay(chain_design(problem, result.directions), result.schedule, 2, path)
    assert after.mean_spatial_error_mm <= base.mean_spatial_error_mm + 1e-9
    fields = np.array([B for _, B in result.schedule])
    assert np.all(np.abs(fields) <= problem.max_field_T + 1e-9)
    if formulation == "insertion":
        change = np.abs(np.diff(np.vstack([np.zeros(3), fields]), axis=0))
        assert np.all(change <= problem.max_field_change_T + 1e-6)


def test_robust_design_is_no_worse_than_nominal_in_its_worst_condition(tmp_path):
    """The active-scenario stage never trades a better worst case away, and says which
    conditions it carried in the NLP."""
    text = small_text("free", "insertion", 1) + "[robust]\nstray_field_mT = 1.0\nstiffness = 0.2\n"
    path = tmp_path / "robust.toml"
    path.write_text(text)
    problem = replace(settle(load_problem(path)), workers=1, max_evaluations=15)
    from mcr_opt.design.multistart import design_conditions

    form = InsertionFormulation(problem, design_conditions(problem))
    start = form.start(np.random.default_rng(0).random(form.sample_dim))
    nominal = form.solve(start)
    robust = form.robustify(nominal)
    worst_nominal = np.max(form.condition_errors(nominal.variables))
    worst_robust = np.max(form.condition_errors(robust.variables))
    assert worst_robust <= worst_nominal + 1e-9
    assert robust.info["active"][0] == "nominal" and len(robust.info["active"]) > 1


def test_unknown_formulation_or_field_parametrization_exits_2_naming_the_key(tmp_path, capsys):
    for text, key in ((small_text("free", "genetic", 1), "solver.formulation"),
                      (small_text("free", "insertion", 1, field="knots"), "field.parametrization")):
        path = tmp_path / "bad.toml"
        path.write_text(text)
        assert main(["solve", str(path), "-o", str(tmp_path / "out"), "--no-progress"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and key in err[0] and str(path) in err[0]
        assert not (tmp_path / "out").exists()


REQUIRED = {
    "top": ["format", "version", "problem", "formulation", "base_frame", "robot", "path", "steps",
            "schedule", "metrics"],
    "robot": ["n_links", "link_length_m", "joint_stiffness_Nm_per_rad", "magnetization_Am2"],
    "step": ["inserted_links", "field_T", "joint_angles_desired_rad", "residual_Nm", "min_hessian_eig"],
    "metrics": ["mean_spatial_error_mm", "step_mean_error_mm", "max_twist_deg", "stable_throughout",
                "solve_time_s", "starts", "starts_converged"],
}


@pytest.mark.parametrize("problem_file", PROBLEMS, ids=[p.stem for p in PROBLEMS])
def test_named_problem_solves_end_to_end(tmp_path, capsys, problem_file, monkeypatch):
    out = tmp_path / "out"
    # a smoke test of the whole command: nominal designs (the robust stage has its own
    # tests and the headline test runs it at default settings)
    # --max-evaluations does not bound the lumen pass (LUMEN_MAX_ITER, 60 IPOPT iterations:
    # 12 of bile_duct_stenosis's 15 s): the pass still runs here, on the same budget as the rest
    import mcr_opt.design.insertion as insertion_module

    monkeypatch.setattr(insertion_module, "LUMEN_MAX_ITER", 6)
    code = main(["solve", str(problem_file), "-o", str(out), "--starts", "1", "--max-evaluations", "6",
                 "--no-robust", "--no-progress"])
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


@pytest.mark.parametrize("name, expected", [("worst", 0.0), ("mean", 0.0), ("quantile", 0.0)])
def test_robust_objective_epigraphs_solve_a_known_min_max(name, expected):
    """min over x of the aggregate of E1 = (x-1)^2 + 1 and E2 = (x+1)^2 + 1: symmetric, so
    every aggregate is least at x = 0 (worst 2, mean 2, CVaR 2), and the epigraph form
    in IPOPT finds it; each objective's value() agrees with the NLP's optimum."""
    import casadi as ca

    from mcr_opt.rig_conditions import OBJECTIVES

    obj = OBJECTIVES[name](0.5)
    x = ca.MX.sym("x")
    E = [(x - 1) ** 2 + 1, (x + 1) ** 2 + 1]
    f, cons, extra = obj.epigraph(E, lambda n, k: ca.MX.sym(n, k))
    X = ca.vertcat(x, *[v for v, *_ in extra])
    g = ca.vertcat(*[c for c, _, _ in cons]) if cons else ca.MX(0, 1)
    solver = ca.nlpsol("s", "ipopt", {"x": X, "f": f, "g": g}, {"ipopt.print_level": 0, "print_time": False,
                                                               "ipopt.sb": "yes"})
    lbx = [-10.0] + [lo for v, lo, _, _ in extra for _ in range(v.numel())]
    ubx = [10.0] + [hi for v, _, hi, _ in extra for _ in range(v.numel())]
    x0 = [0.7] + [s0 for v, _, _, s0 in extra for _ in range(v.numel())]
    x0[1:] = [max(x0[1:] + [3.0])] * len(x0[1:]) if name == "worst" else x0[1:]
    sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=[lo for c, lo, _ in cons for _ in range(c.numel())],
                 ubg=[hi for c, _, hi in cons for _ in range(c.numel())])
    xs = float(sol["x"][0])
    assert xs == pytest.approx(expected, abs=1e-5)
    assert float(sol["f"]) == pytest.approx(obj.value([(xs - 1) ** 2 + 1, (xs + 1) ** 2 + 1]), abs=1e-5)

