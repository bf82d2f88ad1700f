"""The lumen: clearance by hand, the wall's energy derivatives, a closed-form contact,
the solution's lumen keys, the NLP's clearance rows, and bad input (docs/replay.md)."""

import json
import math

import numpy as np
import pytest

from mcr_opt.cli import main
from mcr_opt.lumen import WALLS, Lumen, Tube, lumen_from_json, wall_for
from mcr_opt.replay.contact import ContactChain, LumenContact
from mcr_opt.replay.lapack import DenseChain
from mcr_opt.replay.chain import ChainDesign, replay
from mcr_opt.solution import load_solution
from problem_text import braided_problem

L = 0.01  # link length [m]


def _straight_tube(radius, offset=(0.0, 0.0)):
    """A straight duct along z through (offset_x, offset_y), 0..50 mm."""
    x, y = offset
    return Tube([[x, y, 0.0], [x, y, 0.05]], radius)


def _one_link(k=1e-4, m=2.4e-3):
    return ChainDesign(L, np.array([[k, k, 10 * k]]), np.array([[0.0, 0.0, m]]))


# ----------------------------------------------------------------------------- clearance
@pytest.mark.parametrize("offset_mm", [0.0, 0.4, 1.1])
def test_straight_robot_in_a_tube_has_clearance_R_minus_r_minus_offset(offset_mm):
    """No field: the robot stays straight along z; in a tube of radius R whose axis is
    offset e from it, every point has clearance R - e - r (e < R - r)."""
    design = ChainDesign(L, np.tile([1e-4, 1e-4, 1e-3], (3, 1)), np.zeros((3, 3)))
    R, r, e = 3.5e-3, 1e-3, offset_mm * 1e-3
    contact = LumenContact(_straight_tube(R, (e, 0.0)), r, None)
    result = replay(design, [(s * 1e-3, np.zeros(3)) for s in range(1, 31)], 10, contact=contact)
    for f in result.frames:
        assert f.clearance_mm == pytest.approx((R - e - r) * 1e3, abs=1e-9)
        assert f.contact_force_mN == 0.0 and f.contact_points == []
    m = result.metrics()
    assert m["min_clearance_mm"] == pytest.approx((R - e - r) * 1e3, abs=1e-9) and m["contact_free"]


def test_bent_link_clearance_by_hand():
    """A tilted straight segment: its tip is l sin(a) from the axis, so the clearance there is
    R - l sin(a) - r; past the end of the path the duct goes on straight."""
    a = math.radians(10)
    tube = _straight_tube(2.5e-3)
    tip = np.array([[L * math.sin(a), 0.0, L * math.cos(a)], [2e-3, 0.0, 0.07]])
    assert tube.clearance(tip, 1e-3) == pytest.approx([2.5e-3 - L * math.sin(a) - 1e-3, -0.5e-3], abs=1e-15)
    # the radius is interpolated along the piece: halfway between 1.3 and 3.5 mm
    taper = Tube([[0, 0, 0], [0, 0, 0.01], [0, 0, 0.02]], [1.3e-3, 3.5e-3, 3.5e-3])
    assert taper.project([[0.0, 0.0, 0.005]]).radius[0] == pytest.approx(2.4e-3)


def test_smooth_centerline_passes_through_the_link_points():
    """The lumen's centerline goes through every link point with a continuous tangent, and
    is the straight line on a straight path (so the clearance there is R - d - r by hand)."""
    from mcr_opt import model
    from mcr_opt.lumen import SAMPLES_PER_LINK, smooth_centerline

    P = model.chain_points(np.radians([[0, 0, 0], [0, 30, 0], [0, 50, 0], [0, 60, 0]]), L)
    C, R = smooth_centerline(P, [1.3e-3, 3.5e-3, 3.5e-3, 1.5e-3, 3.5e-3])
    assert np.allclose(C[::SAMPLES_PER_LINK], P, atol=1e-15)
    assert np.allclose(R[::SAMPLES_PER_LINK], [1.3e-3, 3.5e-3, 3.5e-3, 1.5e-3, 3.5e-3])
    d = np.diff(C, axis=0)
    u = d / np.linalg.norm(d, axis=1)[:, None]
    # no corner left: the polyline turns by up to 60 deg at a link point, the curve by < 15 deg per 1 mm
    assert np.min(np.einsum("ij,ij->i", u[:-1], u[1:])) > np.cos(np.radians(15))
    lumen = Lumen(np.full(4, 2.5e-3), 5e-4)
    straight = lumen.tube([[0, 0, 0], [0, 0, L], [0, 0, 2 * L], [0, 0, 3 * L]])
    assert straight.clearance([[0.7e-3, 0, 0.015]], 1e-3)[0] == pytest.approx(0.8e-3, abs=1e-15)


# ----------------------------------------------------------------------------- the wall's derivatives
def test_wall_energy_gradient_and_hessian_match_finite_differences():
    """W(q) of a bent chain pressed into a tapering, kinked lumen, with the touching points
    on the pieces (the radius changing along them) and at a vertex: the analytic gradient
    and Hessian against central differences."""
    rng = np.random.default_rng(1)
    n = 8
    lengths = np.full(n, 1e-3)
    lengths[0] = 0.6e-3  # a partial base segment
    # a right-angle kink at z = 4 mm: points beyond it, leaning away from the turn, are nearest to the vertex
    tube = Tube([[0, 0, 0], [0, 0, 4e-3], [4e-3, 0, 4e-3], [6e-3, 0, 6e-3]], [1.3e-3, 1.5e-3, 1.2e-3, 1.0e-3])
    ev = ContactChain(DenseChain(), tube, 1e-3, 1e4, lambda: lengths)
    kinds = set()
    for lean in (0.08, -0.08):
        q = rng.normal(0, 0.05, (n, 3)) + [0.0, lean, 0.0]
        W, g, H = ev.wall(q, 2)
        assert W > 0
        pr = tube.project(DenseChain().points(q, lengths)[1:])
        touching = pr.distance + 1e-3 - pr.radius > 0
        kinds |= {bool(v) for v in pr.on_vertex[touching]}
        eps = 1e-6
        g_fd, H_fd = np.zeros(3 * n), np.zeros((3 * n, 3 * n))
        for i in range(3 * n):
            d = np.zeros(3 * n)
            d[i] = eps
            Wp, gp, _ = ev.wall((q.ravel() + d).reshape(-1, 3), 1)
            Wm, gm, _ = ev.wall((q.ravel() - d).reshape(-1, 3), 1)
            g_fd[i] = (Wp - Wm) / (2 * eps)
            H_fd[:, i] = (gp - gm) / (2 * eps)
        assert np.max(np.abs(g - g_fd)) < 1e-6 * np.max(np.abs(g))
        assert np.max(np.abs(H - H_fd)) < 1e-6 * np.max(np.abs(H))
        assert np.allclose(H, H.T)
    assert kinds == {True, False}


# ----------------------------------------------------------------------------- closed form
def test_cantilever_pushed_against_a_rigid_wall_balances_the_magnetic_torque():
    """One rigid link, magnetized along its axis, field across it: free, it would turn to
    k q = m B cos q (q ~ 0.44 rad); a rigid wall 1 mm off its axis stops the tip at
    sin q_c = (R - r) / l, and the wall force F balances k q_c = (m B - F l) cos q_c."""
    k, m, B = 1e-4, 2.4e-3, 0.02
    R, r = 2e-3, 1e-3
    lumen = Lumen(np.array([R, R]), 0.0, "rigid")
    k_w = wall_for(lumen, 2 * r, k * L).stiffness_N_per_m2
    contact = LumenContact(_straight_tube(R), r, k_w)
    result = replay(_one_link(k, m), [(L, np.array([B, 0.0, 0.0]))], 1, contact=contact)
    f = result.frames[-1]
    q_c = math.asin((R - r) / L)
    F = (m * B * math.cos(q_c) - k * q_c) / (L * math.cos(q_c))
    # the tip stops at the wall, in it by what the wall law says it takes to carry F
    from mcr_opt.replay.contact import EDGE_M

    sink = F / (k_w * L / 2) + EDGE_M / 2  # the tip point carries half the link (trapezoid)
    assert f.points_m[-1, 0] - (R - r) == pytest.approx(sink, rel=2e-2)
    assert sink < 3e-6
    assert f.joint_angles_rad[0, 1] == pytest.approx(q_c, rel=2e-3)  # the sink turns it 1.3e-4 rad further
    assert f.contact_force_mN == pytest.approx(1e3 * F, rel=1e-3)
    assert f.contact_points == [1] and f.stable
    m_ = result.metrics()
    assert not m_["contact_free"] and m_["max_contact_force_mN"] == pytest.approx(1e3 * F, rel=1e-3)
    # without the wall the link swings through it
    free = replay(_one_link(k, m), [(L, np.array([B, 0.0, 0.0]))], 1,
                  contact=LumenContact(_straight_tube(R), r, None)).frames[-1]
    assert free.clearance_mm < -1.0 and free.contact_force_mN == 0.0


def test_soft_wall_is_vesic_winkler_modulus_of_the_phantom():
    """k_w = 0.65 (E_s b^4 / EI)^(1/12) E_s / (1 - nu^2): 3.57 kPa for the paper's 2 mm,
    500 kPa robot in the 5 kPa phantom (nu 0.45), by hand."""
    EI = 500e3 * math.pi * (2e-3) ** 4 / 64
    k_w = wall_for(Lumen(np.array([3.5e-3] * 2), 5e-4), 2e-3, EI).stiffness_N_per_m2
    assert k_w == pytest.approx(3.57e3, rel=2e-3)
    assert set(WALLS) >= {"soft", "rigid"}


def test_a_lumen_that_is_never_touched_replays_exactly_as_without_one():
    """A wide lumen with the wall on: every frame bit-identical to the replay without a
    lumen, and without a lumen the metrics say so (null clearance)."""
    design = ChainDesign(L, np.tile([5e-5, 5e-5, 1e-3], (3, 1)),
                         np.array([[1e-3, 0, 1e-3], [0, 0, 2e-3], [-1e-3, 0, 1e-3]]))
    rows = [(s * 1e-3, np.array([0.01 * s / 30, 0.0, 0.004])) for s in range(1, 31)]
    plain = replay(design, rows, 10)
    wide = replay(design, rows, 10, contact=LumenContact(_straight_tube(0.2), 1e-3, 1e6))
    for a, b in zip(plain.frames, wide.frames):
        assert np.array_equal(a.joint_angles_rad, b.joint_angles_rad)
        assert a.min_hessian_eig == b.min_hessian_eig
    assert plain.frames[-1].clearance_mm is None
    assert plain.metrics()["min_clearance_mm"] is None and wide.metrics()["min_clearance_mm"] > 100


# ----------------------------------------------------------------------------- files
def _solution_doc(lumen):
    return {"format": "mcr-opt/solution", "version": 1, "problem": "p",
            "robot": {"n_links": 1, "link_length_m": L, "diameter_m": 2e-3,
                      "joint_stiffness_Nm_per_rad": [[1e-4, 1e-4, 1e-3]], "magnetization_Am2": [[0, 0, 2.4e-3]]},
            "path": {"link_points_m": [[0, 0, 0], [0, 0, L]]}, "lumen": lumen,
            "schedule": [{"insertion_m": L, "field_T": [0.02, 0, 0]}]}


def test_solution_lumen_round_trip(tmp_path):
    lumen = Lumen(np.array([1.3e-3, 2e-3]), 2e-4, "rigid", 7e3, 0.4, False)
    path = tmp_path / "s.json"
    path.write_text(json.dumps(_solution_doc(lumen.to_json())))
    back = load_solution(path).lumen
    assert np.allclose(back.radius_m, lumen.radius_m) and back.margin_m == pytest.approx(lumen.margin_m)
    assert (back.wall, back.wall_modulus_Pa, back.wall_poisson, back.designed) == ("rigid", 7e3, 0.4, False)
    assert lumen_from_json(None, 2, path) is None
    # simulate replays with it: the cantilever meets the rigid wall
    out = tmp_path / "sim.json"
    assert main(["simulate", str(path), "-o", str(out), "--segments-per-link", "1"]) == 0
    sim = json.loads(out.read_text())
    assert not sim["metrics"]["contact_free"] and sim["metrics"]["max_contact_force_mN"] > 1.0
    assert "clearance_mm" in sim["frames"][0] and "contact_force_mN" in sim["frames"][0]


@pytest.mark.parametrize("lumen,key", [
    ({"radius_mm": [-1.0, 2.0], "margin_mm": 0.5}, "lumen.radius_mm"),
    ({"radius_mm": [0.9, 2.0], "margin_mm": 0.5}, "lumen.radius_mm"),  # inside the robot
    ({"radius_mm": [1.5, 2.0], "margin_mm": -1}, "lumen.margin_mm"),
    ({"radius_mm": [1.5, 2.0], "wall": "glass"}, "lumen.wall"),
])
def test_bad_solution_lumen_exits_2(capsys, tmp_path, lumen, key):
    path = tmp_path / "s.json"
    path.write_text(json.dumps(_solution_doc(lumen)))
    assert main(["simulate", str(path), "-o", str(tmp_path / "sim.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "s.json" in err[0] and key in err[0], err


GOOD = braided_problem("t", [(0, 0, 0), (0, 30, 0)], increment_mm=5,
                       tail='[solver]\nformulation = "residual"\nstarts = 1\n')


@pytest.mark.parametrize("table,key", [
    ("[lumen]\nradius_mm = -2\n", "lumen.radius_mm"),
    ("[lumen]\nradius_mm = [2, 2]\n", "lumen.radius_mm"),  # one per path point: 3
    ("[lumen]\nradius_mm = 0.8\n", "lumen.radius_mm"),  # narrower than the robot
    ("[lumen]\nradius_mm = 2\nmargin_mm = -0.1\n", "lumen.margin_mm"),
    ("[lumen]\nradius_mm = 2\nwall = \"glass\"\n", "lumen.wall"),
    ("[lumen]\nradius_mm = 2\ncolour = 1\n", "lumen.colour"),
    ("[lumen]\nmargin_mm = 0.5\n", "lumen.radius_mm"),  # no radius and no centerline
])
def test_bad_lumen_table_exits_2(capsys, tmp_path, table, key):
    prob = tmp_path / "p.toml"
    prob.write_text(GOOD + table)
    assert main(["solve", str(prob), "-o", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "p.toml" in err[0] and key in err[0], err
    assert not (tmp_path / "out").exists()


def test_centerline_radius_column(capsys, tmp_path):
    """The radius from the centerline CSV's radius_mm column; a CSV without it, or with a
    bad radius, is refused naming the CSV and the line."""
    from mcr_opt.problem_reader import load_problem

    arc = np.linspace(0, 21, 169)  # a straight 10 mm, then a 30 degree turn; the radius 1.5 + arc / 20 mm
    z = np.where(arc > 10, 10 + (arc - 10) * math.cos(math.radians(30)), arc)
    x = np.where(arc > 10, (arc - 10) * math.sin(math.radians(30)), 0.0)
    csv = tmp_path / "c.csv"
    rows = [f"{a:.4f},0,{b:.4f},{1.5 + c / 20:.4f}" for a, b, c in zip(x, z, arc)]
    csv.write_text("x_mm,y_mm,z_mm,radius_mm\n" + "\n".join(rows) + "\n")
    text = GOOD.replace("[path]", '[path]\ncenterline = "c.csv"\ncenterline_tolerance_deg = 5').replace(
        "[insertion]", "[lumen]\nmargin_mm = 0.2\n[insertion]")
    prob = tmp_path / "p.toml"
    prob.write_text(text)
    lumen = load_problem(prob, check_solver_options=False).lumen
    assert lumen.radius_m * 1e3 == pytest.approx([1.5, 2.0, 2.5], abs=0.02)
    csv.write_text("x_mm,y_mm,z_mm\n" + "\n".join(r.rsplit(",", 1)[0] for r in rows) + "\n")
    assert main(["solve", str(prob), "-o", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "c.csv" in err[0] and "radius_mm" in err[0], err
    csv.write_text("x_mm,y_mm,z_mm,radius_mm\n" + "\n".join(rows[:-1] + ["1,0,20,-3"]) + "\n")
    assert main(["solve", str(prob), "-o", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "c.csv" in err[0] and "radius_mm" in err[0], err


# ----------------------------------------------------------------------------- the design's rows
def test_clearance_rows_jacobian_matches_finite_differences(tmp_path):
    """The NLP's per-row soft-min room in the lumen: its Jacobian against central differences
    of the replay, nominal and with the insertion point moved."""
    from mcr_opt.design.fields import Steps
    from mcr_opt.design.insertion_model import InsertionModel
    from mcr_opt.design.magnetization import profile_for
    from mcr_opt.problem_reader import load_problem
    from mcr_opt.rig_conditions import RigCondition

    from design_problems import settle

    text = braided_problem("small", [(0, 0, 0), (0, 40, 0)], increment_mm=5,
                           tail="[lumen]\nradius_mm = [1.3, 1.8, 1.6]\nmargin_mm = 0.2\n")
    path = tmp_path / "p.toml"
    path.write_text(text)
    problem = settle(load_problem(path))
    prof, fields = profile_for(problem), Steps(problem)
    conditions = [RigCondition(), RigCondition(label="base", base_offset_m=(2e-4, 0, 0), base_rotation_rad=(0, 0.03, 0))]
    model = InsertionModel(problem, prof, fields, conditions)
    rng = np.random.default_rng(3)
    rows = np.tile([6e-3, 1e-3, 3e-3], (fields.rows, 1)) + 1e-3 * rng.normal(size=(fields.rows, 3))
    theta = np.concatenate([prof.from_directions(rng.normal(size=(2, 3))), fields.from_row_fields(rows)])
    h = 1e-6
    for s, cond in enumerate(conditions):
        ev = model.evaluate(theta, s, jacobian=True)
        assert ev.clear.shape == (fields.rows,)
        J_fd = np.zeros_like(ev.J_clear)
        for j in range(len(theta)):
            d = np.zeros_like(theta)
            d[j] = h
            J_fd[:, j] = (model._evaluate(theta + d, cond, False).clear
                          - model._evaluate(theta - d, cond, False).clear) / (2 * h)
        assert np.max(np.abs(ev.J_clear - J_fd)) < 2e-4 * np.max(np.abs(J_fd))
        # the soft minimum is never above the smallest room
        for f, c in zip(ev.replay.frames, ev.clear):
            room = model._room(f.points_m[1:])[0]
            assert c <= room.min() + 1e-12


def test_solve_writes_the_lumen_and_its_metrics(tmp_path, capsys):
    """`solve` carries the lumen into solution.json and takes the clearance metrics from
    the replay in it; `simulate` then replays with it and agrees."""
    prob = tmp_path / "p.toml"
    prob.write_text(GOOD + "[lumen]\nradius_mm = [1.6, 3.0, 3.0]\nmargin_mm = 0.3\nwall = \"rigid\"\n")
    out = tmp_path / "out"
    assert main(["solve", str(prob), "-o", str(out), "--no-progress", "--no-figures", "--no-robust"]) == 0
    doc = json.loads((out / "solution.json").read_text())
    assert doc["lumen"]["radius_mm"] == pytest.approx([1.6, 3.0, 3.0]) and doc["lumen"]["wall"] == "rigid"
    m = doc["metrics"]
    assert set(m) >= {"min_clearance_mm", "contact_free", "max_contact_force_mN"}
    assert m["min_clearance_mm"] <= 0.6 + 1e-9  # the insertion point sits on the centerline: R - r there
    sim = tmp_path / "sim.json"
    assert main(["simulate", str(out / "solution.json"), "-o", str(sim)]) == 0
    sm = json.loads(sim.read_text())["metrics"]
    assert sm["min_clearance_mm"] == pytest.approx(m["min_clearance_mm"], abs=1e-9)
    assert sm["mean_spatial_error_mm"] == pytest.approx(m["mean_spatial_error_mm"], abs=1e-9)
