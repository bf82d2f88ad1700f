"""Designing for the robot as built, and a schedule that makes it identifiable."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from mcr_opt.as_built.document import AsBuilt, load_as_built
from mcr_opt.cli import main
from mcr_opt.problem_reader import load_problem
from mcr_opt.solution import load_solution
from problem_text import braided_problem

PANCREATIC = Path(__file__).resolve().parents[1] / "reference" / "pancreatic_duct.solution.json"


def as_built_file(path, moments, sigma_deg=0.5, scale_sigma=0.01):
    n = len(moments)
    AsBuilt("design.json", np.asarray(moments), np.full(n, sigma_deg), np.ones(n), np.full(n, scale_sigma),
            np.zeros(3), np.zeros(3), 0.1).save(path)
    return path


def test_solve_as_built_keeps_the_identified_moments(tmp_path, capsys):
    problem = tmp_path / "p.toml"
    problem.write_text(braided_problem("p", [[0, 0, 0], [0, 25, 0]], tail="[solver]\nstarts = 1\n"))
    robot = load_problem(problem).robot
    turned = np.array([[0.3, 0.0, 0.95], [0.8, 0.1, 0.6]])
    moments = robot.link_moment_Am2 * turned * np.array([[1.05], [0.93]]) / np.linalg.norm(turned, axis=1)[:, None]
    built = as_built_file(tmp_path / "asbuilt.toml", moments)
    out = tmp_path / "out"
    assert main(["solve", str(problem), "--as-built", str(built), "-o", str(out), "--no-figures", "--no-progress",
                 "--no-robust"]) == 0
    sol = load_solution(out / "solution.json")
    assert np.allclose(sol.moments_body_Am2, moments, rtol=1e-9)  # the robot is built: only fields were designed
    assert sol.design["as_built"] == str(built)
    # robust: the identified uncertainty becomes the fabrication classes of the spec
    from mcr_opt.as_built.design import for_the_robot_as_built

    spec = for_the_robot_as_built(load_problem(problem), built).robust
    sizes = {c.key: c.size for c in spec.classes}
    assert sizes["magnetization_deg"] == pytest.approx(1.0) and sizes["magnetization_scale"] == pytest.approx(0.02)
    # another robot's file (three links) is refused by key, nothing written
    other = as_built_file(tmp_path / "three.toml", np.vstack([moments, moments[:1]]))
    assert main(["solve", str(problem), "--as-built", str(other), "-o", str(tmp_path / "no")]) == 2
    assert "as_built.magnetization_Am2: has 3 links; the problem's robot has 2" in capsys.readouterr().err
    assert not (tmp_path / "no").exists()
    assert load_as_built(built, 2).n_links == 2


def test_characterization_stays_within_every_limit_and_tightens_the_fit(tmp_path, capsys):
    sol_path = tmp_path / "solution.json"
    shutil.copy(PANCREATIC, sol_path)
    out = tmp_path / "char.json"
    assert main(["characterize", str(sol_path), "-o", str(out), "--probes-per-depth", "1", "--noise-mm", "0.1"]) == 0
    char = load_solution(out)
    design = load_solution(sol_path)
    fields = np.array([B for _, B in char.schedule])
    insertions = np.array([s for s, _ in char.schedule])
    assert np.max(np.abs(fields)) <= 30e-3 + 1e-12
    assert np.max(np.abs(np.diff(np.vstack([np.zeros(3), fields]), axis=0))) <= max(
        2e-3, np.max(np.abs(np.diff(np.vstack([np.zeros(3), [B for _, B in design.schedule]]), axis=0)))) + 1e-12
    assert np.all(np.diff(insertions) >= -1e-12) and insertions[-1] == pytest.approx(design.schedule[-1][0])
    assert len(char.schedule) > len(design.schedule)  # probes were added
    assert char.metrics["stable_throughout"]
    report = char.design["characterization"]
    assert np.median(np.array(report["sigma_design"]) / np.array(report["sigma_characterized"])) > 1.2
    assert report["log_det_information_gain"] > 0
    # the same robot: identify accepts logs of the characterization as the design's robot's
    assert char.fingerprint == design.fingerprint
