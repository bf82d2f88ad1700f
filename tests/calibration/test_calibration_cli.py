"""``mcr-opt calibrate`` end to end: files, figures, material in a problem, bad input."""

import math
import tomllib

import numpy as np
import pytest

from mcr_opt.calibration.material import load_material_moduli
from mcr_opt.calibration.synthetic import ramps_csv, specimens_toml, make_example, write_example
from mcr_opt.cli import main
from mcr_opt.errors import InputError
from mcr_opt.problem_reader import load_problem


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """One CLI run on generated data (large-deflection, a short bootstrap), with figures."""
    folder = tmp_path_factory.mktemp("cal")
    ramps, specs = write_example(folder, seed=2)
    out = folder / "out" / "material.toml"
    rc = main(["calibrate", str(ramps), "--specimens", str(specs), "-o", str(out),
               "--model", "large-deflection", "--bootstrap", "40", "--seed", "3"])
    assert rc == 0
    return folder, out


def test_cli_writes_material_and_figures(calibrated):
    folder, out = calibrated
    doc = tomllib.loads(out.read_text())
    assert doc["format"] == "mcr-opt/material" and doc["version"] == 1
    assert doc["model"] == "large-deflection" and "max_angle_deg" not in doc
    truth = {"reinforced": (500, 500, 10000), "unreinforced": (100, 100, 100)}
    for group, moduli in truth.items():
        g = doc["groups"][group]
        np.testing.assert_allclose(g["moduli_kPa"], moduli, rtol=0.02)
        assert g["moduli_kPa"][0] == g["moduli_kPa"][1]  # Ey = Ex (docs/file-formats.md)
        assert np.shape(g["ci95_kPa"]) == (3, 2)
        for mode in ("bending", "twisting"):
            m = g[mode]
            assert m["ci95_kPa"][0] < m["modulus_kPa"] < m["ci95_kPa"][1]
            assert m["n_outliers"] == 18 and m["n_blocks"] == 9
            assert m["rms_residual_deg"] == pytest.approx(0.5, rel=0.15)
            assert {"slope_up_deg_per_mT", "slope_down_deg_per_mT", "hysteresis_relative"} <= set(m)
    for name in ("material_fit.png", "material_residuals.png"):
        assert (out.parent / name).stat().st_size > 10000


def test_problem_file_uses_material(calibrated, tmp_path):
    folder, out = calibrated
    text = """name = "t"
[robot]
n_links = 2
link_length_mm = 10
diameter_mm = 2.0
core_diameter_mm = {core}
magnetization_kA_per_m = 100
material = "{material}"
{extra}
[path]
joint_angles_deg = [[0, 0, 0], [0, 10, 0]]
"""
    doc = tomllib.loads(out.read_text())
    for core, group in ((1.0, "reinforced"), (0.0, "unreinforced")):
        p = tmp_path / f"p{group}.toml"
        p.write_text(text.format(core=core, material=out.as_posix(), extra=""))
        robot = load_problem(p).robot
        np.testing.assert_allclose(np.array(robot.moduli_Pa) / 1e3, doc["groups"][group]["moduli_kPa"])
    p = tmp_path / "bad_group.toml"
    p.write_text(text.format(core=1.0, material=out.as_posix(), extra='material_group = "braided"'))
    with pytest.raises(InputError, match=r"bad_group.toml: robot.material: .*no group 'braided'"):
        load_problem(p)
    p.write_text(text.format(core=1.0, material="nowhere.toml", extra=""))
    with pytest.raises(InputError, match=r"robot.material: material file .*nowhere.toml not found"):
        load_problem(p)


def test_group_without_twisting_data_is_written_but_refused(tmp_path):
    specimens, rows = make_example(seed=4, groups=["reinforced"], n_specimens=1, n_repetitions=2)
    rows = [r for r in rows if r[1] == "bending"]
    specimens = {k: v for k, v in specimens.items() if "bend" in k}
    (tmp_path / "r.csv").write_text(ramps_csv(rows))
    (tmp_path / "s.toml").write_text(specimens_toml(specimens))
    out = tmp_path / "m.toml"
    assert main(["calibrate", str(tmp_path / "r.csv"), "--specimens", str(tmp_path / "s.toml"),
                 "-o", str(out), "--no-figures", "--bootstrap", "10"]) == 0
    g = tomllib.loads(out.read_text())["groups"]["reinforced"]
    assert g["missing"] == ["Ez"] and math.isnan(g["moduli_kPa"][2]) and g["moduli_kPa"][0] > 0
    with pytest.raises(InputError, match=r"m.toml: groups.reinforced.moduli_kPa: .*lacks Ez"):
        load_material_moduli(out, "reinforced", tmp_path / "p.toml", "robot.material")
    assert not list(tmp_path.glob("*.png"))


def test_malformed_material_is_named(tmp_path):
    bad = tmp_path / "m.toml"
    bad.write_text('format = "mcr-opt/material"\nversion = 1\n[groups.reinforced]\nmoduli_kPa = [1, 2]\n')
    with pytest.raises(InputError, match=r"m.toml: groups.reinforced.moduli_kPa: must have shape"):
        load_material_moduli(bad, "reinforced", "p.toml", "robot.material")
    bad.write_text('format = "other"\n')
    with pytest.raises(InputError, match=r"m.toml: format: must be"):
        load_material_moduli(bad, "reinforced", "p.toml", "robot.material")


# ----------------------------------------------------------------------------- bad input
@pytest.fixture
def small(tmp_path):
    specimens, rows = make_example(seed=5, groups=["reinforced"], n_specimens=1, n_repetitions=1)
    ramps, specs = tmp_path / "ramps.csv", tmp_path / "specimens.toml"
    ramps.write_text(ramps_csv(rows))
    specs.write_text(specimens_toml(specimens))
    return tmp_path, ramps, specs


def _edit_csv(path, line, column, value):
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[line - 1].split(",")
    cells[header.index(column)] = value
    lines[line - 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


CSV_CASES = [
    ("not-a-number", 7, "angle_deg", "abc", r"ramps.csv: line 7, column angle_deg: must be a number"),
    ("nan", 9, "field_mT", "nan", r"ramps.csv: line 9, column field_mT: must be finite"),
    ("mode", 4, "mode", "stretching", r"ramps.csv: line 4, column mode: must be one of bending, twisting"),
    ("specimen", 12, "specimen", "X-9", r"ramps.csv: line 12, column specimen: specimen 'X-9' is not in"),
    ("repetition", 5, "repetition", "1.5", r"ramps.csv: line 5, column repetition: must be an integer"),
    ("angle-range", 6, "angle_deg", "400", r"ramps.csv: line 6, column angle_deg: must be <= 180"),
]


@pytest.mark.parametrize("case", CSV_CASES, ids=[c[0] for c in CSV_CASES])
def test_bad_csv_cell_exits_2_naming_line_and_column(small, capsys, case):
    folder, ramps, specs = small
    _, line, column, value, message = case
    _edit_csv(ramps, line, column, value)
    _expect_refusal(folder, ramps, specs, capsys, message)


def test_missing_column_and_short_row(small, capsys):
    folder, ramps, specs = small
    lines = ramps.read_text().splitlines()
    ramps.write_text("\n".join([lines[0].replace(",angle_deg", "")] + lines[1:]) + "\n")
    _expect_refusal(folder, ramps, specs, capsys, r"ramps.csv: line 1: missing column 'angle_deg'")
    lines[20] = lines[20].rsplit(",", 1)[0]
    ramps.write_text("\n".join(lines) + "\n")
    _expect_refusal(folder, ramps, specs, capsys, r"ramps.csv: line 21: expected 5 fields, got 4")


SPEC_CASES = [
    ("missing-key", "magnetization_kA_per_m = 100.0\n", "",
     r"specimens.toml: R-bend-1.magnetization_kA_per_m: is required"),
    ("negative-diameter", "diameter_mm = 2.0\n", "diameter_mm = -2.0\n",
     r"specimens.toml: R-bend-1.diameter_mm: must be >= 0.05"),
    ("unknown-key", "group = ", "colour = \"red\"\ngroup = ", r"specimens.toml: R-bend-1.colour: unknown key"),
    ("core", "core_diameter_mm = 1.0\n", "core_diameter_mm = 2.5\n",
     r"specimens.toml: R-bend-1.core_diameter_mm: must be smaller than diameter_mm"),
]


@pytest.mark.parametrize("case", SPEC_CASES, ids=[c[0] for c in SPEC_CASES])
def test_bad_specimens_exit_2_naming_key(small, capsys, case):
    folder, ramps, specs = small
    _, old, new, message = case
    specs.write_text(specs.read_text().replace(old, new, 1))
    _expect_refusal(folder, ramps, specs, capsys, message)


def test_bad_option_and_missing_file(small, capsys):
    folder, ramps, specs = small
    _expect_refusal(folder, ramps, specs, capsys, r"--max-angle-deg: must be in", extra=["--max-angle-deg", "0"])
    _expect_refusal(folder, folder / "none.csv", specs, capsys, r"none.csv: file not found")


def test_too_few_readings_under_cutoff(small, capsys):
    folder, ramps, specs = small
    _expect_refusal(folder, ramps, specs, capsys, r"ramps.csv: group reinforced, bending: only \d+ readings",
                    extra=["--max-angle-deg", "0.01"])


def _expect_refusal(folder, ramps, specs, capsys, message, extra=()):
    out = folder / "material.toml"
    rc = main(["calibrate", str(ramps), "--specimens", str(specs), "-o", str(out), *extra])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert len(err.splitlines()) == 1, err
    assert __import__("re").search(message, err), err
    assert not out.exists() and not list(folder.glob("*.png"))
