"""Centerlines of surfaces with a known answer (docs/anatomy.md): swept tubes along a 3-D
helix with a varying radius and a stenosis, clean and with 0.05 mm vertex noise, a
bifurcation, and the bad inputs (open mesh, no route) that exit 2."""

import tomllib

import numpy as np
import pytest
import trimesh

from mcr_opt import model
from mcr_opt.anatomy import synthetic
from mcr_opt.anatomy.centerline import extract_centerline
from mcr_opt.anatomy.frame import base_frame, to_base
from mcr_opt.anatomy.mesh import SurfaceDistance, check_closed, read_surface
from mcr_opt.anatomy.voxels import grid_for, inside_mask
from mcr_opt.cli import main
from mcr_opt.errors import InputError
from mcr_opt.planning.cloud import read_centerline_columns
from mcr_opt.problem_reader import load_problem

CAP_SKIP_MM = 2.5  # beyond one radius (2.3 mm at most here) of the capped ends


@pytest.fixture(scope="module")
def helix():
    return synthetic.helix_duct()


def _run_centerline(tmp_path, mesh, name, capsys, *extra):
    stl = tmp_path / f"{name}.stl"
    mesh.export(stl)
    out = tmp_path / f"{name}.csv"
    start, end = synthetic.helix_points()[[0, -1]]
    code = main(["centerline", str(stl), "--start", *map(str, start), "--end", *map(str, end), "-o", str(out), *extra])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    return out, printed.out


def _score(points, radius, curve, true_radius):
    d, r = synthetic.distance_to_curve(points, curve, true_radius)
    s = synthetic.arc_length(points)
    keep = (s > CAP_SKIP_MM) & (s < s[-1] - CAP_SKIP_MM)
    return d[keep], np.abs(radius - r)[keep]


def _stenosis_found(points, radius, curve):
    """Distance from the narrowest centerline point (caps left out) to the true stenosis."""
    s = synthetic.arc_length(points)
    keep = (s > CAP_SKIP_MM) & (s < s[-1] - CAP_SKIP_MM)
    i = np.flatnonzero(keep)[np.argmin(radius[keep])]
    true = curve[np.searchsorted(synthetic.arc_length(curve), 18.0)]  # stenosed_radius' default centre
    return float(np.linalg.norm(points[i] - true))


def test_helix_clean_meets_the_accuracy_goals(tmp_path, capsys, helix):
    out, _ = _run_centerline(tmp_path, helix.mesh, "helix", capsys)
    assert out.read_text().splitlines()[0] == "x_mm,y_mm,z_mm,radius_mm"
    table = read_centerline_columns(out, ("radius_mm",))
    pts, rad = table[:, :3], table[:, 3]
    assert np.max(np.linalg.norm(np.diff(pts, axis=0), axis=1)) <= 0.5 + 1e-9
    d, dr = _score(pts, rad, helix.curves[0], helix.radii[0])
    assert d.max() < 0.2 and np.median(d) < 0.1, (d.max(), np.median(d))
    assert dr.max() < 0.15 and np.median(dr) < 0.08, (dr.max(), np.median(dr))
    assert _stenosis_found(pts, rad, helix.curves[0]) < 0.5
    # the end points are the centerline's points nearest to --start and --end
    assert np.linalg.norm(pts[0] - helix.curves[0][0]) < 0.3
    assert np.linalg.norm(pts[-1] - helix.curves[0][-1]) < 0.3


def test_helix_with_vertex_noise_in_the_base_frame(tmp_path, capsys, helix):
    noisy = synthetic.with_vertex_noise(helix.mesh, 0.05, seed=1)
    out, printed = _run_centerline(tmp_path, noisy, "noisy", capsys, "--base-frame")
    table = read_centerline_columns(out, ("radius_mm",))
    base, rad = table[:, :3], table[:, 3]
    # base frame: the insertion point at the origin, the duct leaving along +z
    assert np.allclose(base[0], 0.0, atol=1e-4)
    head = base[synthetic.arc_length(base) < 2.0]
    assert (head[-1] / np.linalg.norm(head[-1]))[2] > 0.98
    # the printed [base_frame] takes the rows back to the mesh frame: p = o + R p_base
    frame = tomllib.loads(printed[printed.index("[base_frame]"):printed.index("wrote")])["base_frame"]
    R = np.array(frame["rotation"])
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-8) and np.linalg.det(R) > 0
    pts = np.array(frame["origin_mm"]) + base @ R.T
    d, dr = _score(pts, rad, helix.curves[0], helix.radii[0])
    assert d.max() < 0.2 and np.median(d) < 0.1, (d.max(), np.median(d))
    assert dr.max() < 0.15 and np.median(dr) < 0.08, (dr.max(), np.median(dr))
    assert _stenosis_found(pts, rad, helix.curves[0]) < 0.5
    # the CSV feeds the problem: [path] centerline is planned, [lumen] takes its radius column
    problem_path = tmp_path / "helix.toml"
    problem_path.write_text(HELIX_PROBLEM)
    problem = load_problem(problem_path, check_solver_options=False)
    link_points = model.chain_points(problem.path_joint_angles_rad, problem.robot.link_length_m) * 1e3
    nearest = np.argmin(np.linalg.norm(link_points[:, None] - base[None], axis=2), axis=1)
    assert np.allclose(problem.lumen.radius_m * 1e3, rad[nearest])
    assert np.all(np.linalg.norm(link_points[:, None] - base[None], axis=2).min(axis=1) < 0.3)
    assert main(["plan", str(out), "--problem", str(problem_path), "-o", str(tmp_path / "path.toml")]) == 0


HELIX_PROBLEM = """name = "helix"
[robot]
n_links = 3
link_length_mm = 8
diameter_mm = 2.0
magnetization_kA_per_m = 100
moduli_kPa = [500, 500, 10000]
[path]
centerline = "noisy.csv"
[lumen]
margin_mm = 0.1
"""


def test_bifurcation_takes_the_side_branch_between_the_points():
    duct = synthetic.bifurcation()
    trunk_to_side = duct.curves[1]
    line = extract_centerline(duct.mesh, trunk_to_side[0], trunk_to_side[-1])
    d, r = synthetic.distance_to_curve(line.points_mm, trunk_to_side, duct.radii[1])
    d_other, _ = synthetic.distance_to_curve(line.points_mm, duct.curves[0])
    s = line.arc_mm
    junction = np.array([0.0, 0.0, 20.0])
    away = (np.linalg.norm(line.points_mm - junction, axis=1) > 5.0) & (s > CAP_SKIP_MM) & (s < s[-1] - CAP_SKIP_MM)
    assert d[away].max() < 0.2 and np.median(d[away]) < 0.1
    assert np.abs(line.radius_mm - r)[away].max() < 0.15
    past = away & (line.points_mm[:, 2] > 22.0)  # in a daughter: the side one, not the other
    assert past.sum() > 20 and np.all(d_other[past] > 1.0)
    assert np.all(d <= 0.5)  # the junction itself is crossed close to both true centerlines


def test_open_mesh_and_no_route_exit_2(tmp_path, capsys):
    tube = synthetic.helix_duct(ring_spacing_mm=1.0, n_around=16).mesh
    opened = tube.copy()
    opened.update_faces(np.arange(len(opened.faces)) >= 3)
    opened.export(tmp_path / "open.stl")
    args = ["--start", "0", "0", "0", "--end", "-6", "-6", "14", "-o", str(tmp_path / "c.csv")]
    assert main(["centerline", str(tmp_path / "open.stl"), *args]) == 2
    err = capsys.readouterr().err
    assert "open.stl: surface: is not closed" in err and len(err.strip().splitlines()) == 1
    # two separate tubes: no route from one to the other
    a = synthetic.sweep_tube(np.linspace([0, 0, 0], [0, 0, 10], 11), 1.0, 16)
    b = a.copy()
    b.apply_translation([5.0, 0, 0])
    trimesh.util.concatenate([a, b]).export(tmp_path / "two.obj")
    code = main(["centerline", str(tmp_path / "two.obj"), "--start", "0", "0", "0", "--end", "5", "0", "10",
                 "-o", str(tmp_path / "c.csv")])
    err = capsys.readouterr().err
    assert code == 2 and "two.obj: --start/--end: no route" in err
    assert not (tmp_path / "c.csv").exists()
    for bad in (["--step-mm", "0.8"], ["--start", "nan", "0", "0"]):
        assert main(["centerline", str(tmp_path / "two.obj"), *args, *bad]) == 2
        assert capsys.readouterr().err.count("\n") == 1
    (tmp_path / "junk.stl").write_text("solid x\nfacet oops\n")
    assert main(["centerline", str(tmp_path / "junk.stl"), *args]) == 2
    assert "junk.stl" in capsys.readouterr().err


def test_surface_checks_and_inside_out():
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=3.0)
    inverted = sphere.copy()
    inverted.invert()
    assert check_closed(inverted).volume == pytest.approx(sphere.volume)
    doubled = trimesh.Trimesh(np.vstack([sphere.vertices]), np.vstack([sphere.faces, sphere.faces[:1]]),
                              process=False)
    with pytest.raises(InputError, match="more than two triangles"):
        check_closed(doubled)
    flipped = sphere.faces.copy()
    flipped[0] = flipped[0, ::-1]
    with pytest.raises(InputError, match="inconsistent triangle winding"):
        check_closed(trimesh.Trimesh(sphere.vertices, flipped, process=False))


def test_distances_and_inside_against_brute_force():
    from trimesh.triangles import closest_point

    mesh = synthetic.helix_duct(ring_spacing_mm=0.8, n_around=12).mesh
    rng = np.random.default_rng(0)
    lo, hi = mesh.bounds
    p = rng.uniform(lo, hi, (60, 3))
    brute = np.array([np.min(np.linalg.norm(closest_point(mesh.triangles, np.repeat(q[None], len(mesh.faces), 0))
                                            - q, axis=1)) for q in p])
    sd = SurfaceDistance(mesh, max_edge=0.5)
    assert np.allclose(sd.exact(p)[0], brute, atol=1e-9)
    assert np.all(sd.fast(p) >= brute - 1e-9)
    # ray-parity inside: the voxel count times the cell volume is the enclosed volume
    grid = grid_for(mesh, 0.1)
    assert inside_mask(mesh, grid).sum() * 0.1**3 == pytest.approx(mesh.volume, rel=0.01)


def test_base_frame_of_a_planar_duct_is_the_xz_plane():
    s = np.linspace(0, 30, 121)
    pts = np.stack([20 * (1 - np.cos(s / 20)), np.zeros_like(s), 20 * np.sin(s / 20)], axis=1)
    R0 = trimesh.transformations.random_rotation_matrix(np.random.default_rng(3).random(3))[:3, :3]
    mesh_frame = pts @ R0.T + [4.0, -2.0, 7.0]
    o, R = base_frame(mesh_frame)
    back = to_base(mesh_frame, o, R)
    assert np.allclose(back[:, 1], 0.0, atol=1e-9)  # planar: y = 0
    assert np.all(back[1:, 0] > 0) and np.allclose(back, pts, atol=0.01)  # bends towards +x


def test_mesh_reader_names_the_format(tmp_path):
    (tmp_path / "duct.ply").write_text("ply\n")
    with pytest.raises(InputError, match="duct.ply: file: unknown mesh format"):
        read_surface(tmp_path / "duct.ply")
