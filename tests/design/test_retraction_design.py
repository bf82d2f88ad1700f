"""The retraction design (mcr_opt/design/retraction.py): its model's implicit-function
derivatives against central differences of the replay, and the design against the
insertion run backwards it starts from."""

import numpy as np
import pytest

from mcr_opt.design.retraction import RetractionModel, design_retraction
from mcr_opt.replay.retraction import reversed_schedule
from design_problems import small

JACOBIAN_RTOL = 2e-4  # central differences of a replay (equilibria solved to 1e-10 torque)
DIRECTIONS = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]])


def insertion(problem):
    rows = problem.robot.n_links * problem.segments_per_link
    return [(problem.increment_m * r, np.array([6e-3 * r / rows, 0.5e-3, 3e-3])) for r in range(1, rows + 1)]


def test_retraction_model_jacobians_match_finite_differences(tmp_path):
    problem = small(tmp_path)
    model = RetractionModel(problem, DIRECTIONS, insertion(problem))
    rng = np.random.default_rng(5)
    b = model.start_variables(reversed_schedule(model.insertion_schedule)) + 0.02 * rng.normal(size=model.n_theta)
    ev = model.evaluate(b, jacobian=True)
    assert model.replay(b).result.stable_throughout
    h = 1e-6
    for name in ("residuals", "eig", "jump"):
        J = getattr(ev, "J_" + name)
        fd = np.column_stack([(getattr(model.evaluate(b + h * e), name) - getattr(model.evaluate(b - h * e), name))
                              / (2 * h) for e in np.eye(model.n_theta)])
        scale = max(np.max(np.abs(fd)), 1e-12)
        assert np.max(np.abs(J - fd)) <= JACOBIAN_RTOL * scale, name


def test_designed_retraction_is_stable_and_no_worse_than_the_reversed_insertion(tmp_path):
    problem = small(tmp_path)
    doc = design_retraction(problem, DIRECTIONS, insertion(problem))
    assert doc["version"] == 1 and doc["design"]["field_parametrization"] == "rows"
    rows = problem.robot.n_links * problem.segments_per_link
    assert [r["insertion_m"] for r in doc["schedule"]] == \
        [problem.increment_m * k for k in range(rows - 1, -1, -1)]
    assert doc["design"]["objective"] <= doc["design"]["objective_reversed"] + 1e-12
    assert doc["metrics"]["stable_throughout"]
    if doc["source"] == "designed":  # the follow-the-leader error is what it minimised
        assert doc["metrics"]["mean_path_error_mm"] <= doc["reversed_metrics"]["mean_path_error_mm"] + 1e-9
    dB = np.diff(np.vstack([insertion(problem)[-1][1]] + [r["field_T"] for r in doc["schedule"]]), axis=0)
    assert np.max(np.abs(dB)) <= problem.max_field_change_T * (1 + 1e-6)


def test_solve_retract_writes_the_retraction_that_simulate_replays(tmp_path, capsys):
    import json

    from mcr_opt.cli import main
    from problem_text import braided_problem

    prob = tmp_path / "p.toml"
    prob.write_text(braided_problem("t", [(0, 0, 0), (0, 30, 0)], increment_mm=5,
                                    tail='[solver]\nformulation = "residual"\nstarts = 1\n'))
    out = tmp_path / "out"
    assert main(["solve", str(prob), "-o", str(out), "--no-progress", "--no-figures", "--retract"]) == 0
    assert "retraction:" in (out / "report.txt").read_text()
    doc = json.loads((out / "solution.json").read_text())
    assert doc["retraction"]["version"] == 1 and doc["retraction"]["source"] in ("designed", "reversed")
    sim = tmp_path / "sim.json"
    capsys.readouterr()
    assert main(["simulate", str(out / "solution.json"), "-o", str(sim), "--retract",
                 "--segments-per-link", "2"]) == 0
    frames = json.loads(sim.read_text())["frames"]
    assert [f["field_T"] for f in frames] == [r["field_T"] for r in doc["retraction"]["schedule"]]
    got, written = json.loads(sim.read_text())["metrics"], doc["retraction"]["metrics"]
    assert set(got) == set(written)
    for key, value in written.items():  # the same replay (eigenvalue searches started elsewhere)
        assert got[key] == (value if value is None or isinstance(value, (bool, dict))
                            else pytest.approx(value, rel=1e-9, abs=1e-12)), key


def test_fixed_field_writes_the_reversed_insertion(tmp_path):
    from mcr_opt.design.formulations import settle
    from mcr_opt.design.retraction import retraction_table
    from mcr_opt.problem_reader import load_problem
    from problem_text import braided_problem

    prob = tmp_path / "fixed.toml"
    prob.write_text(braided_problem("f", [(0, 0, 0), (0, 30, 0)], increment_mm=5,
                                    tail='[field]\nfixed_mT = [5, 0, 2]\n[solver]\nformulation = "residual"\n'))
    problem = settle(load_problem(prob))
    rows = [(problem.increment_m * r, np.array([5e-3, 0.0, 2e-3])) for r in range(1, 5)]
    doc = design_retraction(problem, DIRECTIONS, rows)
    assert doc["source"] == "reversed" and doc["design"] is None
    assert [r["field_T"] for r in doc["schedule"]] == [[5e-3, 0.0, 2e-3]] * 4
    assert "retraction: reversed" in retraction_table(doc)
