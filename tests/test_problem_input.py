"""Bad input of every kind: exit 2, one line naming file and key, nothing written (docs/file-formats.md)."""

import json
from pathlib import Path

import pytest

from mcr_opt.cli import main
from problem_text import braided_problem

GOOD = braided_problem("t", [(0, 0, 0), (0, 30, 0)], increment_mm=5,
                       tail='[solver]\nformulation = "residual"\nstarts = 1\n')


def _run(capsys, tmp_path, text, *extra):
    prob = tmp_path / "p.toml"
    prob.write_text(text)
    out = tmp_path / "out"
    code = main(["solve", str(prob), "-o", str(out), "--no-progress", *extra])
    err = capsys.readouterr().err.strip().splitlines()
    return code, err, out


CASES = [
    ("name = ", "name", 'name = "t"', 'title = "t"'),  # missing name (and unknown key)
    ("unknown", "robot.colour", "n_links = 2", 'n_links = 2\ncolour = "red"'),
    ("n_links", "robot.n_links", "n_links = 2", "n_links = 0"),
    ("n_links_float", "robot.n_links", "n_links = 2", "n_links = 2.5"),
    ("moduli", "robot.moduli_kPa", "moduli_kPa = [500, 500, 10000]", "moduli_kPa = [500, 500]"),
    ("moduli_neg", "robot.moduli_kPa", "moduli_kPa = [500, 500, 10000]", "moduli_kPa = [500, -5, 10000]"),
    ("core", "robot.core_diameter_mm", "core_diameter_mm = 1.0", "core_diameter_mm = 2.0"),
    ("path_shape", "path.joint_angles_deg", "[[0, 0, 0], [0, 30, 0]]", "[[0, 0, 0]]"),
    ("path_text", "path.joint_angles_deg", "[[0, 0, 0], [0, 30, 0]]", '[[0, 0, 0], [0, "a", 0]]'),
    ("increment", "insertion.increment_mm", "increment_mm = 5", "increment_mm = 3"),
    ("formulation", "solver.formulation", 'formulation = "residual"', 'formulation = "magic"'),
    ("starts", "solver.starts", "starts = 1", "starts = 0"),
    ("profile", "magnetization.profile", "[path]", '[magnetization]\nprofile = "spiral"\n[path]'),
    ("fixed_field", "field.fixed_mT", "[path]", "[field]\nmax_mT = 30\nfixed_mT = [40, 0, 0]\n[path]"),
    ("rotation", "base_frame.rotation", "[path]", "[base_frame]\nrotation = [[1,0,0],[0,1,0],[0,0,2]]\n[path]"),
    ("fixed_dirs", "magnetization.directions", "[path]", '[magnetization]\nprofile = "fixed"\n[path]'),
]


@pytest.mark.parametrize("label,key,old,new", CASES, ids=[c[0] for c in CASES])
def test_bad_problem_exits_2_naming_key(capsys, tmp_path, label, key, old, new):
    assert old in GOOD
    code, err, out = _run(capsys, tmp_path, GOOD.replace(old, new, 1))
    assert code == 2
    assert len(err) == 1, err
    assert "p.toml" in err[0] and key in err[0], err[0]
    assert "Traceback" not in err[0]
    assert not out.exists()


def test_malformed_and_missing_files(capsys, tmp_path):
    code, err, out = _run(capsys, tmp_path, "name = [unclosed")
    assert code == 2 and len(err) == 1 and "p.toml" in err[0] and "malformed" in err[0]
    code = main(["solve", str(tmp_path / "nope.toml"), "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "nope.toml" in err[0]


def test_bad_command_line_values(capsys, tmp_path):
    code, err, out = _run(capsys, tmp_path, GOOD, "--starts", "0")
    assert code == 2 and len(err) == 1 and "--starts" in err[0]
    assert not out.exists()


def _solution(tmp_path, capsys):
    code, _, out = _run(capsys, tmp_path, GOOD, "--no-figures")
    assert code == 0
    return out / "solution.json"


def test_bad_solution_files_for_simulate(capsys, tmp_path):
    sol_path = _solution(tmp_path, capsys)
    good = json.loads(sol_path.read_text())
    edits = {
        "format": lambda d: d.update(format="other"),
        "schedule[0].field_T": lambda d: d["schedule"][0].update(field_T=[0, "x", 0]),
        "schedule[1].insertion_m": lambda d: d["schedule"][1].update(insertion_m=1.0),
        "robot.magnetization_Am2": lambda d: d["robot"].update(magnetization_Am2=[[0, 0, 1]]),
        "robot.joint_stiffness_Nm_per_rad": lambda d: d["robot"].update(
            joint_stiffness_Nm_per_rad=[[1, 1, 1], [1, -1, 1]]),
    }
    for key, edit in edits.items():
        doc = json.loads(json.dumps(good))
        edit(doc)
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps(doc))
        sim = tmp_path / "sim.json"
        code = main(["simulate", str(bad), "-o", str(sim)])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2, key
        assert len(err) == 1 and "bad.json" in err[0] and key in err[0], (key, err)
        assert not sim.exists()
    (tmp_path / "trunc.json").write_text(sol_path.read_text()[:100])
    code = main(["simulate", str(tmp_path / "trunc.json"), "-o", str(tmp_path / "s.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "trunc.json" in err[0]
    code = main(["simulate", str(sol_path), "-o", str(tmp_path / "s.json"), "--segments-per-link", "0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and "--segments-per-link" in err[0]


def test_no_partial_outputs_left_behind(capsys, tmp_path):
    """Outputs are written via temp files; nothing with a temp suffix may remain."""
    sol_path = _solution(tmp_path, capsys)
    leftovers = [p for p in Path(sol_path).parent.iterdir() if p.name.endswith(".tmp")]
    assert leftovers == []


def test_centerline_that_disagrees_with_joint_angles_is_refused(capsys, tmp_path):
    csv = Path(__file__).resolve().parents[1] / "problems" / "paths" / "bile_duct.csv"
    text = braided_problem("t", [(0, 0, 0), (0, 30, 0), (0, 50, 0), (0, 60, 0), (0, 45, 0)])
    text = text.replace("[insertion]", f'centerline = "{csv}"\n[insertion]')
    code, err, out = _run(capsys, tmp_path, text)
    assert code == 2 and len(err) == 1
    assert "p.toml: path.centerline" in err[0] and "deg" in err[0]
    assert not out.exists()
