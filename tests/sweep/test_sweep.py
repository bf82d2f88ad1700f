"""``mcr-opt sweep``: a small grid on a local Dask cluster, and bad sweep files."""

import csv

import pytest

import mcr_opt
from mcr_opt.cli import main
from problem_text import braided_problem

BASE = braided_problem("three_links", [(0, 0, 0), (0, 30, 0), (0, 40, 0)], increment_mm=2,
                       tail='[solver]\nformulation = "continuation"\nseed = 0\n')

SWEEP = """problem = "base.toml"
[grid]
ez_over_ex = [1, 20]
max_field_mT = [25]
[solver]
formulation = "residual"
starts = 2
[output]
map = ["mean_spatial_error_mm", "stable_throughout"]
"""


SCORED = """problem = "base.toml"
[grid]
ez_over_ex = [1, 20]
ex_kPa = [250, 1000]
[solver]
formulation = "residual"
starts = 1
[score]
monte_carlo = 3
[output]
map = ["worst_declared_mm", "monte_carlo_p95_mm", "max_twist_any_deg"]
"""


def write(tmp_path, sweep=SWEEP):
    (tmp_path / "base.toml").write_text(BASE)
    path = tmp_path / "sweep.toml"
    path.write_text(sweep)
    return path


def test_small_sweep_on_local_cluster(tmp_path):
    out = tmp_path / "out"
    rc = main(["sweep", str(write(tmp_path)), "-o", str(out), "--workers", "2"])
    assert rc == 0
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert [(float(r["ez_over_ex"]), float(r["max_field_mT"])) for r in rows] == [(1.0, 25.0), (20.0, 25.0)]
    for r in rows:
        assert float(r["Ez_kPa"]) == pytest.approx(500 * float(r["ez_over_ex"]))
        assert r["formulation"] == "residual" and int(r["starts"]) == 2
        # each grid point is the design of that point's own problem, solved directly
        ratio = float(r["ez_over_ex"])
        point = tmp_path / f"point_{ratio:g}.toml"
        point.write_text(BASE.replace("moduli_kPa = [500, 500, 10000]", f"moduli_kPa = [500, 500, {500 * ratio:g}]")
                         .replace("[solver]", "[field]\nmax_mT = 25\n[solver]")
                         .replace('formulation = "continuation"', 'formulation = "residual"\nstarts = 2'))
        alone = mcr_opt.solve(mcr_opt.load_problem(point), workers=1, robust=False)
        assert float(r["mean_spatial_error_mm"]) == pytest.approx(alone.metrics["mean_spatial_error_mm"], rel=1e-5)
        assert r["stable_throughout"] == str(alone.metrics["stable_throughout"])
    png = (out / "heatmap.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 1000


@pytest.mark.parametrize("edit, key", [
    (lambda s: s.replace('problem = "base.toml"', 'problem = "missing.toml"'), "problem"),
    (lambda s: s.replace("ez_over_ex = [1, 20]", "ez_over_ex = []"), "grid.ez_over_ex"),
    (lambda s: s.replace("ez_over_ex = [1, 20]", "ez_over_ex = [1, -2]"), "grid.ez_over_ex[1]"),
    (lambda s: s.replace("max_field_mT = [25]", 'max_field_mT = ["25"]'), "grid.max_field_mT[0]"),
    (lambda s: s.replace("max_field_mT = [25]\n", ""), "grid.max_field_mT"),
    (lambda s: s.replace('formulation = "residual"', 'formulation = "ga"'), "solver.formulation"),
    (lambda s: s.replace("starts = 2", "starts = 0"), "solver.starts"),
    (lambda s: s.replace('map = ["mean_spatial_error_mm", "stable_throughout"]', 'map = ["bend"]'), "output.map"),
    (lambda s: s + "colour = 1\n", "output.colour"),
    (lambda s: s.replace("[grid]", "grid_points = 3\n[grid]"), "grid_points"),
    (lambda s: "[grid\n", None),
    # the bending-modulus axis and the scored points
    (lambda s: SCORED.replace("ex_kPa = [250, 1000]", "ex_kPa = [250, 1000]\nmax_field_mT = [25]"), "grid.ex_kPa"),
    (lambda s: SCORED.replace("ex_kPa = [250, 1000]", "ex_kPa = [0, 1000]"), "grid.ex_kPa[0]"),
    (lambda s: SCORED.replace("starts = 1", "starts = 1\nrobust = true"), "solver.robust"),
    (lambda s: SCORED.replace("starts = 1", 'starts = 1\nrobust = "yes"'), "solver.robust"),
    (lambda s: SCORED.replace("[score]\nmonte_carlo = 3\n", ""), "output.map"),
    (lambda s: SCORED.replace("monte_carlo = 3", "monte_carlo = -1"), "score.monte_carlo"),
])
def test_bad_sweep_file_exits_2_with_one_line(tmp_path, capsys, edit, key):
    path = write(tmp_path, edit(SWEEP))
    rc = main(["sweep", str(path), "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert str(path) in err or "missing.toml" in err
    if key is not None:
        assert f": {key}: " in err
    assert not (tmp_path / "out").exists()


def test_bad_workers_exit_2(tmp_path, capsys):
    rc = main(["sweep", str(write(tmp_path)), "-o", str(tmp_path / "out"), "--workers", "0"])
    assert rc == 2 and capsys.readouterr().err.count("\n") == 1


def test_bad_base_problem_names_the_base_file(tmp_path, capsys):
    path = write(tmp_path)
    (tmp_path / "base.toml").write_text(BASE.replace("n_links = 3", "n_links = 0"))
    rc = main(["sweep", str(path), "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1
    assert "base.toml: robot.n_links: " in err


def test_foreign_output_folder_refused_before_the_cluster_starts(tmp_path, capsys, monkeypatch):
    """OUT is replaced as a unit: a folder holding other files is refused at once."""
    import distributed

    def must_not_start(*args, **kwargs):
        raise AssertionError("the cluster started before the output folder was checked")

    monkeypatch.setattr(distributed, "LocalCluster", must_not_start)
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    rc = main(["sweep", str(write(tmp_path)), "-o", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "notes.txt" in err[0], err
    assert (out / "notes.txt").read_text() == "mine"


def test_bending_modulus_axis_and_scored_points(tmp_path):
    """Ex as the second axis, every point judged under the rig's errors: the moduli are
    the grid's, and the scores are the robustness report's own numbers for that design."""
    out = tmp_path / "out"
    assert main(["sweep", str(write(tmp_path, SCORED)), "-o", str(out), "--workers", "1"]) == 0
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert [(float(r["ez_over_ex"]), float(r["Ex_kPa"])) for r in rows] == [(1, 250), (1, 1000), (20, 250),
                                                                          (20, 1000)]
    for r in rows:
        assert float(r["Ez_kPa"]) == pytest.approx(float(r["ez_over_ex"]) * float(r["Ex_kPa"]))
        # the worst declared scenario includes the nominal rig, so it is never below the nominal error
        assert float(r["worst_declared_mm"]) >= float(r["mean_spatial_error_mm"]) - 1e-9
        assert float(r["monte_carlo_p95_mm"]) >= 0 and r["worst_declared_label"]
        assert float(r["max_twist_any_deg"]) >= float(r["max_twist_deg"]) - 1e-9
        assert r["robust_design"] == "False"
    assert (out / "heatmap.png").read_bytes().startswith(b"\x89PNG")
