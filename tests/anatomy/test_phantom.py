"""``mcr-opt phantom``: the lumen's mold is one closed solid whose channel is the lumen
(the distance of its wall from the lumen's centerline equals the lumen's radius)."""

from pathlib import Path

import numpy as np
import pytest
import trimesh

from mcr_opt import model
from mcr_opt.anatomy.phantom import EXTEND_MM
from mcr_opt.cli import main
from mcr_opt.problem_reader import load_problem

from problem_text import braided_problem

TOL_MM = 0.05
BILE_DUCT = str(Path(__file__).resolve().parents[2] / "problems" / "bile_duct.toml")


def _wall_error_mm(points_mm, problem):
    """|distance from the lumen's centerline - the lumen's radius| of wall points between the
    path's two ends (the flat end faces of the continued channel left out)."""
    tube = problem.lumen.tube(model.chain_points(problem.path_joint_angles_rad, problem.robot.link_length_m))
    pr = tube.project(np.asarray(points_mm) * 1e-3)
    length = tube.arc0[-1] + tube.lengths[-1]
    within = (pr.arc > 1e-4) & (pr.arc < length - 1e-4)
    return np.abs(pr.distance - pr.radius)[within] * 1e3


def _phantom(tmp_path, problem_path, capsys, *extra):
    out = tmp_path / "phantom.stl"
    code = main(["phantom", str(problem_path), "-o", str(out), *extra])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    mesh = trimesh.load_mesh(out)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    return mesh


def test_bile_duct_imprint_channel_is_the_lumen(tmp_path, capsys):
    problem_path = BILE_DUCT
    problem = load_problem(problem_path, check_solver_options=False)
    mesh = _phantom(tmp_path, problem_path, capsys)
    # the path lies in the base x-z plane: the mold's section there is the channel's outline
    seg = trimesh.intersections.mesh_plane(mesh, [0, 1, 0], [0, 0, 0])
    t = np.linspace(0, 1, 5)[:, None, None]
    pts = (seg[None, :, 0] * (1 - t) + seg[None, :, 1] * t).reshape(-1, 3)
    err = _wall_error_mm(pts, problem)
    assert len(err) > 500 and err.max() < TOL_MM, err.max()
    # channel depth (default: the largest lumen diameter, 7 mm) on a 3 mm plate below it
    assert mesh.bounds[1, 1] == pytest.approx(3.5, abs=1e-6)
    assert mesh.bounds[0, 1] == pytest.approx(-3.5 - 3.0, abs=1e-6)
    deeper = _phantom(tmp_path, problem_path, capsys, "--depth-mm", "20", "--base-mm", "2")
    assert deeper.bounds[:, 1] == pytest.approx([-12.0, 10.0], abs=1e-6)


def test_3d_lumen_core_and_flange(tmp_path, capsys):
    path = tmp_path / "duct3d.toml"
    path.write_text(braided_problem("duct3d", [[0, 0, 0], [10, 30, 0], [-15, 40, 0], [20, 30, 0]],
                                    tail="[lumen]\nradius_mm = [1.5, 3.0, 3.0, 2.5, 2.5]\n"))
    problem = load_problem(path, check_solver_options=False)
    core = _phantom(tmp_path, path, capsys)
    err = _wall_error_mm(core.vertices, problem)
    assert len(err) > 1000 and err.max() < TOL_MM, err.max()
    # the core runs EXTEND_MM past both ends of the path
    tip = model.chain_points(problem.path_joint_angles_rad, problem.robot.link_length_m)[-1] * 1e3
    assert np.max(np.linalg.norm(core.vertices - tip, axis=1)) > EXTEND_MM
    flanged = _phantom(tmp_path, path, capsys, "--base-mm", "2")
    assert flanged.volume > core.volume + 2.0 * (2 * (3.0 + 5.0)) ** 2 * 0.9
    assert main(["phantom", str(path), "-o", str(tmp_path / "x.stl"), "--depth-mm", "10"]) == 2
    assert "--depth-mm" in capsys.readouterr().err


def test_phantom_bad_input_exits_2(tmp_path, capsys):
    path = tmp_path / "nolumen.toml"
    path.write_text(braided_problem("nolumen", [[0, 0, 0], [0, 30, 0]]))
    assert main(["phantom", str(path), "-o", str(tmp_path / "p.stl")]) == 2
    assert "nolumen.toml: lumen:" in capsys.readouterr().err
    assert main(["phantom", BILE_DUCT, "-o", str(tmp_path / "p.obj")]) == 2
    assert main(["phantom", BILE_DUCT, "-o", str(tmp_path / "p.stl"), "--base-mm", "-1"]) == 2
    assert not list(tmp_path.glob("p.*"))
