"""Coil model and fit, the shipped hardware examples, and bad rig/coil/CSV inputs
(exit 2, one line naming file and key)."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from mcr_opt.cli import main
from mcr_opt.rig.coil import fit_coil, read_coil_file
from mcr_opt.rig.config import read_rig, read_schedule

HARDWARE = Path(__file__).resolve().parents[2] / "hardware"
TRUE_M = np.array([[2.2, 0.15, -0.08], [-0.05, 1.9, 0.12], [0.1, -0.03, 2.05]])
TRUE_OFFSET = np.array([0.04, -0.02, 0.06])


def write_csv(path: Path, currents, fields, header="I_x_A,I_y_A,I_z_A,B_x_mT,B_y_mT,B_z_mT"):
    lines = [header] + [",".join(f"{v:.6f}" for v in (*i, *b)) for i, b in zip(currents, fields)]
    path.write_text("\n".join(lines) + "\n")
    return path


def synthetic(n=40, noise=0.0, seed=1):
    rng = np.random.default_rng(seed)
    currents = rng.uniform(-10, 10, (n, 3))
    return currents, currents @ TRUE_M.T + TRUE_OFFSET + rng.normal(0, noise, (n, 3)) * (noise > 0)


def test_fit_recovers_a_known_matrix_exactly():
    fit = fit_coil(*synthetic())
    np.testing.assert_allclose(fit.model.mT_per_A, TRUE_M, atol=1e-10)
    np.testing.assert_allclose(fit.model.offset_mT, TRUE_OFFSET, atol=1e-10)
    assert fit.rms_error_mT < 1e-10


def test_fit_with_noise_reports_the_noise(tmp_path, capsys):
    noise = 0.02  # mT, a teslameter's
    csv = write_csv(tmp_path / "m.csv", *synthetic(n=200, noise=noise))
    out = tmp_path / "coil.toml"
    assert main(["coil-fit", str(csv), "-o", str(out)]) == 0
    assert "rms" in capsys.readouterr().out
    model = read_coil_file(out)
    # 200 readings over +-10 A: coefficients to ~0.1 % of 2 mT/A, rms error ~ the noise.
    np.testing.assert_allclose(model.mT_per_A, TRUE_M, atol=2e-3)
    np.testing.assert_allclose(model.offset_mT, TRUE_OFFSET, atol=1e-2)
    report = tomllib.loads(out.read_text())["fit"]
    assert report["points"] == 200 and report["rms_error_mT"] == pytest.approx(noise, rel=0.2)
    # Currents round-trip through the model.
    b = np.array([12.0, -3.0, 7.5])
    np.testing.assert_allclose(model.field_mT(model.currents_A(b)), b, atol=1e-12)


def test_shipped_example_files_agree():
    """hardware/: coil-fit on the example CSV gives the example coil file, which the
    example rig file names; and the generator's true coil is recovered."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("gen", HARDWARE / "make_example_coil_data.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    shipped = read_coil_file(HARDWARE / "example_coil.toml")
    np.testing.assert_allclose(shipped.mT_per_A, gen.TRUE_mT_PER_A, atol=2e-3)
    np.testing.assert_allclose(shipped.offset_mT, gen.TRUE_OFFSET_mT, atol=1e-2)
    rig = read_rig(HARDWARE / "example_rig.toml")
    np.testing.assert_allclose(rig.coil.mT_per_A, shipped.mT_per_A)
    assert rig.rate_hz == 2 and rig.steps_per_mm == 200 and rig.supplies[0].protocol.protocol == "scpi"


def test_example_rig_dry_run(tmp_path, capsys):
    sol = tmp_path / "sol.json"
    sol.write_text(json.dumps({"format": "mcr-opt/solution", "version": 1,
                               "robot": {"n_links": 5, "link_length_m": 0.01}, "schedule": [
        {"insertion_m": 0.001, "field_T": [0.01, 0, 0]}, {"insertion_m": 0.002, "field_T": [0, 0.02, 0]}]}))
    assert main(["run", str(sol), "--rig", str(HARDWARE / "example_rig.toml"), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "inserter G0 A200" in out and "x        OUTP OFF" in out


# ----------------------------------------------------------------------------- bad input
def one_line_error(capsys, argv, *needles):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    for needle in needles:
        assert needle in err[0], err[0]


def set_cell(text, row, col, value):
    lines = [line.split(",") for line in text.splitlines()]
    lines[row][col] = value
    return "\n".join(",".join(cells) for cells in lines) + "\n"


@pytest.mark.parametrize("edit, key", [
    (lambda t: t.replace("I_y_A,", "I_q_A,"), "missing column(s) I_y_A"),
    (lambda t: set_cell(t, 2, 4, "abc"), "line 3, B_y_mT: must be a number"),
    (lambda t: set_cell(t, 1, 0, "inf"), "line 2, I_x_A: must be finite"),
    (lambda t: "\n".join(t.splitlines()[:4]), "at least 5 readings"),
])
def test_bad_csv(tmp_path, capsys, edit, key):
    csv = write_csv(tmp_path / "m.csv", *synthetic(n=10))
    csv.write_text(edit(csv.read_text()))
    out = tmp_path / "coil.toml"
    one_line_error(capsys, ["coil-fit", str(csv), "-o", str(out)], str(csv), key)
    assert not out.exists()


def test_csv_columns_in_any_order_with_extra_ones(tmp_path):
    currents, fields = synthetic(n=10)
    lines = ["note,B_z_mT,I_x_A,B_x_mT,I_y_A,B_y_mT,I_z_A"]
    lines += [f"r{k},{b[2]},{i[0]},{b[0]},{i[1]},{b[1]},{i[2]}" for k, (i, b) in enumerate(zip(currents, fields))]
    csv = tmp_path / "m.csv"
    csv.write_text("\n".join(lines) + "\n")
    assert main(["coil-fit", str(csv), "-o", str(tmp_path / "c.toml")]) == 0
    np.testing.assert_allclose(read_coil_file(tmp_path / "c.toml").mT_per_A, TRUE_M, atol=1e-5)


def test_csv_with_currents_on_two_axes_only(tmp_path, capsys):
    currents, fields = synthetic(n=10)
    currents[:, 2] = 0.0
    csv = write_csv(tmp_path / "m.csv", currents, fields)
    one_line_error(capsys, ["coil-fit", str(csv), "-o", str(tmp_path / "c.toml")], "do not vary all three")


def test_missing_csv(tmp_path, capsys):
    one_line_error(capsys, ["coil-fit", str(tmp_path / "nope.csv"), "-o", str(tmp_path / "c.toml")],
                   "file not found")


RIG = """\
[coil]
mT_per_A = [[2.0, 0, 0], [0, 2.0, 0], [0, 0, 2.0]]
max_current_A = 15
max_field_mT = 30
[supplies.x]
port = "/dev/null0"
[supplies.y]
port = "/dev/null1"
[supplies.z]
port = "/dev/null2"
[inserter]
port = "/dev/null3"
steps_per_mm = 200
"""


@pytest.mark.parametrize("edit, key", [
    (lambda t: t + "[timing]\nrate_hz = 0\n", "timing.rate_hz"),
    (lambda t: t + "[timing]\nrat_hz = 2\n", "timing.rat_hz: unknown key"),
    (lambda t: t.replace("[supplies.z]\nport = \"/dev/null2\"\n", ""), "supplies.z: is required"),
    (lambda t: t.replace('port = "/dev/null1"', 'port = "/dev/null1"\nprotocol = "dxkdp"'),
     "supplies.y.protocol: unknown protocol 'dxkdp'"),
    (lambda t: t.replace('port = "/dev/null1"', 'port = "/dev/null1"\nprotocol = "nosuch.module:X"'),
     "supplies.y.protocol: cannot load"),
    (lambda t: t.replace("[[2.0, 0, 0], [0, 2.0, 0], [0, 0, 2.0]]", "[[2.0, 0, 0], [2.0, 0, 0], [0, 0, 2.0]]"),
     "coil.mT_per_A: is singular"),
    (lambda t: t.replace("max_current_A = 15", "max_current_A = [15, -1, 15]"), "coil.max_current_A"),
    (lambda t: t.replace("[coil]\n", '[coil]\nfile = "c.toml"\n'), "coil.mT_per_A: give either"),
    (lambda t: t.replace("steps_per_mm = 200", "steps_per_mm = true"), "inserter.steps_per_mm"),
    (lambda t: t.replace('port = "/dev/null0"', 'port = "/dev/null0"\noptions = {address = 1}'),
     "supplies.x.options.address: unknown option"),
    (lambda t: t.replace("[coil]", "[coil"), "malformed TOML"),
])
def test_bad_rig_file(tmp_path, capsys, edit, key):
    rig = tmp_path / "rig.toml"
    rig.write_text(edit(RIG))
    sol = tmp_path / "sol.json"
    sol.write_text(json.dumps({"format": "mcr-opt/solution", "version": 1,
                               "robot": {"n_links": 5, "link_length_m": 0.01},
                               "schedule": [{"insertion_m": 0.001, "field_T": [0, 0, 0]}]}))
    one_line_error(capsys, ["run", str(sol), "--rig", str(rig), "--dry-run"], str(rig), key)


def test_rig_names_a_coil_file(tmp_path):
    (tmp_path / "coil.toml").write_text("[coil]\nmT_per_A = [[1, 0, 0], [0, 2, 0], [0, 0, 4]]\n"
                                        "offset_mT = [0.1, 0, 0]\n[fit]\npoints = 9\n")
    rig = tmp_path / "rig.toml"
    rig.write_text(RIG.replace("mT_per_A = [[2.0, 0, 0], [0, 2.0, 0], [0, 0, 2.0]]", 'file = "coil.toml"'))
    config = read_rig(rig)
    np.testing.assert_allclose(config.coil.currents_A([1.1, 2, 4]), [1, 1, 1])


@pytest.mark.parametrize("solution, key", [
    ({"format": "mcr-opt/simulation", "version": 1, "schedule": []}, "format"),
    ({"format": "mcr-opt/solution", "version": 1}, "schedule: must be a non-empty list"),
    ({"format": "mcr-opt/solution", "version": 1, "schedule": [{"insertion_m": 0.001}]},
     "schedule[0].field_T: is required"),
    ({"format": "mcr-opt/solution", "version": 1, "schedule": [{"insertion_m": "1", "field_T": [0, 0, 0]}]},
     "schedule[0].insertion_m: must be a number"),
    ({"format": "mcr-opt/solution", "version": 1, "schedule": [{"insertion_m": 0.001, "field_T": [0, 0]}]},
     "schedule[0].field_T: must have shape (3)"),
])
def test_bad_solution(tmp_path, capsys, solution, key):
    rig = tmp_path / "rig.toml"
    rig.write_text(RIG)
    sol = tmp_path / "sol.json"
    solution = {"robot": {"n_links": 5, "link_length_m": 0.01}, **solution}  # bounds the insertion
    sol.write_text(json.dumps(solution))
    one_line_error(capsys, ["run", str(sol), "--rig", str(rig), "--dry-run"], str(sol), key)


def test_steps_round_on_the_cumulative_insertion(tmp_path):
    """0.3 mm rows at 10.5 steps/mm (3.15 steps a row): 3 or 4 steps a row, summing to
    the whole insertion's steps, never a drifting sum of per-row roundings."""
    rig = tmp_path / "rig.toml"
    rig.write_text(RIG.replace("steps_per_mm = 200", "steps_per_mm = 10.5"))
    sol = tmp_path / "sol.json"
    schedule = [{"insertion_m": 0.0003 * (r + 1), "field_T": [0, 0, 0]} for r in range(20)]
    sol.write_text(json.dumps({"format": "mcr-opt/solution", "version": 1, "schedule": schedule,
                               "robot": {"n_links": 1, "link_length_m": 0.01},
                               "insertion": {"increment_m": 0.0003}}))
    rows = read_schedule(sol, read_rig(rig))
    assert sum(r.steps for r in rows) == round(10.5 * 6.0)
    assert {r.steps for r in rows} <= {3, 4}
