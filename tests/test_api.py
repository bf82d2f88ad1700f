"""The Python API (docs/python-api.md): the same checks as the commands, in code."""

import io
import json

import numpy as np
import pytest

import mcr_opt
from mcr_opt.cli import main
from problem_text import braided_problem


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    folder = tmp_path_factory.mktemp("api")
    path = folder / "small.toml"
    path.write_text(braided_problem("small", [[0, 0, 0], [0, 20, 0], [0, 30, 0]],
                                    tail="[lumen]\nradius_mm = 3.5\n[solver]\nstarts = 1\n"))
    problem = mcr_opt.load_problem(path).replace(starts=1, workers=1)
    # a log, not a terminal: one progress line per finished start
    from mcr_opt.design.outcome import LineProgress, design_problem

    log = io.StringIO()
    solution = design_problem(problem, robust=False, progress=LineProgress(0, "small", stream=log)).solution
    return folder, problem, solution, log.getvalue()


def test_progress_is_one_line_per_start(small):
    lines = small[3].splitlines()
    assert [line.split(": start ")[1].split(" done")[0] for line in lines] == ["1/1"], lines
    assert all("best" in line for line in lines)


def test_typos_and_wrong_files_are_named(tmp_path, capsys):
    typo = tmp_path / "typo.toml"
    typo.write_text(braided_problem("typo", [[0, 0, 0]]).replace("link_length_mm", "link_lenght_mm"))
    with pytest.raises(mcr_opt.InputError, match=r"robot\.link_lenght_mm: unknown key \(did you mean `link_length_mm`\?\)"):
        mcr_opt.load_problem(typo)
    # a longer namesake of a missing key is not taken for its misspelling
    core = tmp_path / "core.toml"
    core.write_text(braided_problem("core", [[0, 0, 0]]).replace("diameter_mm = 2.0\n", ""))
    with pytest.raises(mcr_opt.InputError, match=r"robot\.diameter_mm: is required"):
        mcr_opt.load_problem(core)
    assert main(["simulate", str(typo), "-o", str(tmp_path / "sim.json")]) == 2
    assert "typo.toml: not a solution file" in capsys.readouterr().err


def test_replace_is_checked_and_names_the_key(small):
    _, problem, _, _ = small
    softer = problem.replace(robot=problem.robot.replace(moduli_kPa=(500, 500, 5000)))
    assert softer.robot.moduli_Pa == (5e5, 5e5, 5e6)
    assert problem.robot.moduli_Pa == (5e5, 5e5, 1e7)  # frozen: the original is unchanged
    with pytest.raises(mcr_opt.InputError, match=r"robot\.moduli_kPa: values must be >= 0.1"):
        problem.robot.replace(moduli_kPa=(500, 500, 0))
    with pytest.raises(mcr_opt.InputError, match=r"robot\.diametr_mm: unknown key"):
        problem.robot.replace(diametr_mm=3)
    # a cross-section check: the lumen (3.5 mm) must stay wider than the robot
    with pytest.raises(mcr_opt.InputError, match=r"lumen\.radius_mm: must exceed the robot's radius \(4 mm\)"):
        problem.replace(robot=problem.robot.replace(diameter_mm=8))
    wider = problem.replace(lumen=problem.lumen.replace(radius_mm=[4, 4, 4.5, 5]))
    assert wider.lumen.allowed_offset_m(1e-3) == pytest.approx([2.5e-3, 2.5e-3, 3e-3, 3.5e-3])
    with pytest.raises(mcr_opt.InputError, match=r"lumen\.radius_mm: must have shape \(4\), got \(2\)"):
        problem.replace(lumen=problem.lumen.replace(radius_mm=[4, 4]))  # one per path point: validate
    with pytest.raises(mcr_opt.InputError, match=r"insertion\.increment_mm: must divide"):
        problem.replace(increment_m=3e-3)
    with pytest.raises(mcr_opt.InputError, match=r"solver\.starts"):
        mcr_opt.solve(problem, starts=0)


def test_solve_simulate_save_load(small, tmp_path):
    _, problem, solution, _ = small
    assert solution.metrics["starts"] == 1 and solution.design["robust"] is None
    assert solution.lumen is not None and solution.metrics["min_clearance_mm"] is not None
    out = tmp_path / "solution.json"
    solution.save(out)
    again = mcr_opt.load_solution(out)
    assert again.metrics == solution.metrics and again.design == solution.design
    np.testing.assert_array_equal(again.moments_body_Am2, solution.moments_body_Am2)
    nominal = mcr_opt.simulate(again)
    # the replay at the default resolution is the one the solve's metrics came from
    assert nominal.metrics["mean_spatial_error_mm"] == pytest.approx(solution.metrics["mean_spatial_error_mm"],
                                                                     abs=1e-9)
    softer = mcr_opt.simulate(again, stiffness_scale=0.5)
    assert softer.metrics["mean_spatial_error_mm"] != pytest.approx(nominal.metrics["mean_spatial_error_mm"])
    assert softer.document["rig_condition"]["stiffness_scale"] == 0.5
    # the command writes what the API returns
    sim_file = tmp_path / "sim.json"
    assert main(["simulate", str(out), "-o", str(sim_file), "--stiffness-scale", "0.5"]) == 0
    assert json.loads(sim_file.read_text())["metrics"] == softer.metrics
    with pytest.raises(mcr_opt.InputError, match=r"stifness_scale: unknown option"):
        mcr_opt.simulate(again, stifness_scale=0.5)
    with pytest.raises(mcr_opt.InputError, match=r"--stiffness-scale"):
        mcr_opt.simulate(again, stiffness_scale=-1)


def test_load_problem_override_names_the_key(small):
    folder = small[0]
    with pytest.raises(mcr_opt.InputError, match=r"startz: unknown override"):
        mcr_opt.load_problem(folder / "small.toml", startz=3)
