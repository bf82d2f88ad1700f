"""Gravity and buoyancy: the model's load term against its definition, finite differences,
the symbolic model, the compiled kernel, and the cantilever's closed forms (small
deflection, and the elastica under self-weight solved independently with solve_bvp)."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_bvp

from mcr_opt import model, model_symbolic
from mcr_opt.environment import ROBOT_DENSITY, Environment, mix_density
from mcr_opt.replay.kernel import load as load_kernel
from mcr_opt.replay.lapack import DenseChain
from mcr_opt.replay.chain import equilibrium
from mcr_opt.replay.semiseparable import KernelChain
from problem_text import braided_problem


def _chain(n, seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(0, 0.5, (n, 3))
    k = rng.uniform(1, 2, (n, 3))
    m = rng.normal(0, 1, (n, 3))
    B = rng.normal(0, 1, 3)
    lengths = rng.uniform(0.5, 1.5, n)
    gravity = (model.gravity_moments(lengths), rng.normal(0, 1, 3))
    return q, k, m, B, lengths, gravity


def test_robot_density_is_the_one_to_one_mix():
    """1:1 by mass of NdFeB (7500) and Ecoflex (1070): 1873 kg/m^3, the default 1870."""
    rho = mix_density(7500.0, 1070.0)
    assert rho == pytest.approx(1872.8, abs=0.1)
    assert abs(ROBOT_DENSITY - rho) < 5
    env = Environment((0.0, 0.0, -9.81), 1870.0, 1000.0)
    w = env.weight_N_per_m(2e-3)
    assert w == pytest.approx([0, 0, -870 * math.pi * 1e-6 * 9.81])
    assert not Environment().active and not Environment((0, 0, -9.81), 1000.0, 1000.0).active


@pytest.mark.parametrize("n", [1, 2, 7])
def test_gravity_energy_is_the_weight_at_each_link_midpoint(n):
    """- sum_i (R_i n_i) . w equals - sum_i w l_i . (centre of link i)."""
    q, k, m, B, lengths, gravity = _chain(n, n)
    rots = model.chain_rotations(q)
    pts = model.points_from_rotations(rots, lengths)
    centres = pts[:-1] + 0.5 * rots[:, :, 2] * lengths[:, None]
    expected = -sum(lengths[i] * gravity[1] @ centres[i] for i in range(n))
    U = model.energy(q, k, m, B, gravity=gravity)
    assert U - model.energy(q, k, m, B) == pytest.approx(expected, rel=1e-12, abs=1e-14)


@pytest.mark.parametrize("n", [1, 3, 6])
def test_gravity_gradient_and_hessian_match_finite_differences(n):
    q, k, m, B, _, gravity = _chain(n, 10 + n)
    U, g, H = model.energy_derivatives(q, k, m, B, gravity=gravity)
    assert U == pytest.approx(model.energy(q, k, m, B, gravity=gravity), rel=1e-13)
    U2, g2 = model.energy_gradient(q, k, m, B, gravity=gravity)
    assert U2 == pytest.approx(U, rel=1e-13) and np.allclose(g2, g, rtol=0, atol=1e-13)
    qf, h = q.reshape(-1), 1e-6
    g_fd = np.empty(3 * n)
    H_fd = np.empty((3 * n, 3 * n))
    for j in range(3 * n):
        d = np.zeros(3 * n)
        d[j] = h
        plus, minus = (qf + d).reshape(-1, 3), (qf - d).reshape(-1, 3)
        g_fd[j] = (model.energy(plus, k, m, B, gravity=gravity) - model.energy(minus, k, m, B, gravity=gravity)) / (2 * h)
        H_fd[:, j] = (model.energy_gradient(plus, k, m, B, gravity=gravity)[1]
                      - model.energy_gradient(minus, k, m, B, gravity=gravity)[1]) / (2 * h)
    assert np.max(np.abs(g - g_fd)) < 1e-8 * max(1.0, np.max(np.abs(g)))
    assert np.max(np.abs(H - H_fd)) < 1e-7 * max(1.0, np.max(np.abs(H)))
    assert np.array_equal(H, H.T)


@pytest.mark.parametrize("n", [2, 8])
def test_rank_five_generators_and_pivots(n):
    """The rank-5 generators rebuild the Hessian, and the O(n) pivots count its eigenvalues
    below any shift (Sylvester)."""
    q, k, m, B, _, gravity = _chain(n, 20 + n)
    _, _, H = model.energy_derivatives(q, k, m, B, gravity=gravity)
    a, b, kk = model.hessian_generators(q, k, m, B, gravity=gravity)
    assert a.shape == b.shape == (3 * n, 5)
    L = np.tril(a @ b.T)
    L.flat[::3 * n + 1] += kk
    assert np.allclose(np.where(np.tril(np.ones_like(H, dtype=bool)), L, L.T), H, rtol=0, atol=1e-12)
    w = np.linalg.eigvalsh(H)
    for mu in (w[0] - 0.1, 0.5 * (w[0] + w[1]), w[-1] + 0.1):
        assert int(np.sum(model.ldl_pivots(a, b, kk, mu) < 0)) == int(np.sum(w < mu))


def test_no_gravity_is_the_plain_model_bit_for_bit():
    q, k, m, B, lengths, gravity = _chain(5, 3)
    U0, g0, H0 = model.energy_derivatives(q, k, m, B)
    U1, g1, H1 = model.energy_derivatives(q, k, m, B, gravity=(gravity[0], np.zeros(3)))
    assert U0 == U1 and np.array_equal(g0, g1)
    assert np.allclose(H0, H1, rtol=0, atol=0)


def test_symbolic_gravity_matches_numeric():
    casadi = pytest.importorskip("casadi")
    n = 4
    q, k, m, B, _, gravity = _chain(n, 31)
    fns = model_symbolic.chain_functions(n, True)
    args = (q.reshape(-1), m.reshape(-1), k.reshape(-1), B, gravity[0].reshape(-1), gravity[1])
    U, g, H = model.energy_derivatives(q, k, m, B, gravity=gravity)
    assert float(fns["energy"](*args)) == pytest.approx(U, rel=1e-12)
    assert np.allclose(np.array(fns["gradient"](*args)).reshape(-1), g, rtol=0, atol=1e-12)
    assert np.allclose(np.array(fns["hessian"](*args)), H, rtol=0, atol=1e-12)
    # the generators, the pivots and the lifted recursion (rank 5)
    qs = casadi.SX.sym("q", 3 * n)
    a_s, b_s = model_symbolic.symbolic_generators(qs, casadi.DM(m.reshape(-1)), casadi.DM(B),
                                                  (casadi.DM(gravity[0].reshape(-1)), casadi.DM(gravity[1])))
    f = casadi.Function("gen", [qs], [a_s, b_s])
    a_num, b_num, kk = model.hessian_generators(q, k, m, B, gravity=gravity)
    a_sym, b_sym = (np.array(x) for x in f(q.reshape(-1)))
    assert np.allclose(a_sym, a_num, atol=1e-12) and np.allclose(b_sym, b_num, atol=1e-12)
    mu = float(np.linalg.eigvalsh(H)[0]) - 0.5
    piv = np.array(model_symbolic.pivot_function(n, True)(*args[:4], mu, *args[4:])).reshape(-1)
    D, C, Ps = model.ldl_recursion(a_num, b_num, kk, mu)
    assert np.allclose(piv, D, rtol=1e-10, atol=1e-10)
    packed = np.array([[P[i, j] for i, j in model_symbolic.packed_indices(5)] for P in Ps[1:]]).reshape(-1)
    sizes = model_symbolic.lifted_sizes(n, 5)
    assert (len(D), C.size, packed.size) == sizes
    res = model_symbolic.lifted_pivot_function(n, True)(*args[:4], mu, D, C.reshape(-1), packed, *args[4:])
    assert np.max(np.abs(np.array(res))) < 1e-10


def test_eigen_directional_with_gravity():
    """v^T H v of the design's eigenvalue Function equals the numeric Hessian's, gravity in."""
    pytest.importorskip("casadi")
    from mcr_opt.design.eigen import eigen_directional

    n = 5
    q, k, m, B, _, gravity = _chain(n, 41)
    _, _, H = model.energy_derivatives(q, k, m, B, gravity=gravity)
    w, V = np.linalg.eigh(H)
    c, dc_dq, _, _ = eigen_directional(n, True)(q.reshape(-1), m.reshape(-1), k.reshape(-1), B, V[:, 0],
                                                gravity[0].reshape(-1), gravity[1])
    assert float(c) == pytest.approx(w[0], rel=1e-10)
    # d lambda / d q against central differences of eigvalsh
    h, qf = 1e-6, q.reshape(-1)
    fd = np.empty(3 * n)
    for j in range(3 * n):
        d = np.zeros(3 * n)
        d[j] = h
        lo = np.linalg.eigvalsh(model.energy_derivatives((qf - d).reshape(-1, 3), k, m, B, gravity=gravity)[2])[0]
        hi = np.linalg.eigvalsh(model.energy_derivatives((qf + d).reshape(-1, 3), k, m, B, gravity=gravity)[2])[0]
        fd[j] = (hi - lo) / (2 * h)
    assert np.allclose(np.array(dc_dq).reshape(-1), fd, rtol=1e-5, atol=1e-6)


@pytest.mark.skipif(load_kernel() is None, reason="no C compiler: the structured path is not available")
@pytest.mark.parametrize("n", [1, 4, 30])
def test_kernel_rank_five_matches_the_dense_model(n):
    q, k, m, B, _, gravity = _chain(n, 50 + n)
    k = k + 15.0 * (n > 1)  # positive definite for the solve
    ev, dense = KernelChain(load_kernel()), DenseChain()
    U, g, Hs = ev.derivatives(q, k, m, B, gravity)
    U_d, g_d, Hd = dense.derivatives(q, k, m, B, gravity)
    H = model.energy_derivatives(q, k, m, B, gravity=gravity)[2]
    assert Hs.rank == 5
    assert U == pytest.approx(U_d, rel=1e-13, abs=1e-13) and np.allclose(g, g_d, rtol=0, atol=1e-12)
    assert ev.energy(q, k, m, B, gravity) == pytest.approx(U, rel=1e-13, abs=1e-13)
    lower = np.tril(np.ones_like(H, dtype=bool))
    assert np.allclose(Hs.dense_lower()[lower], H[lower], rtol=0, atol=1e-11)
    x = np.random.default_rng(n).normal(size=3 * n)
    assert np.allclose(Hs.product(x), H @ x, rtol=0, atol=1e-10)
    w = np.linalg.eigvalsh(H)
    assert Hs.min_eigenvalue() == pytest.approx(w[0], rel=1e-8, abs=1e-10)
    mu = 0.5 * (w[0] + w[1])
    assert Hs.inertia(mu)[0] == int(np.sum(w <= mu))
    if Hs.positive_definite:
        assert np.allclose(Hs.solve(x), np.linalg.solve(H, x), rtol=1e-10, atol=1e-12)


# ------------------------------------------------------------------ closed forms
L_BEAM, EI = 0.05, 3.93e-7  # the bile-duct robot: 50 mm, Ex Ix of 500 kPa at 2 mm


def _cantilever_tip(n_seg, w0):
    """Tip of a horizontal cantilever (base frame: along +z, the load along -x) of n_seg
    rigid segments under its own weight w0 [N/m], from the replay's equilibrium search."""
    l = L_BEAM / n_seg
    k = np.tile([EI / l, EI / l, EI / l], (n_seg, 1))
    gravity = (model.gravity_moments(np.full(n_seg, l)), np.array([-w0, 0.0, 0.0]))
    q, _, ok = equilibrium(np.zeros((n_seg, 3)), k, np.zeros((n_seg, 3)), np.zeros(3), EI / l, gravity=gravity)
    assert ok
    return model.chain_points(q, l)[-1]


def test_small_deflection_cantilever_under_its_own_weight():
    """Tip deflection w L^4 / (8 E I) within 1 %. The rigid-link chain (springs at each
    segment's proximal end) over-deflects by about 2 / n_seg (first order in the segment
    length), so 400 segments; 200 have twice the error of 400."""
    w0 = 0.01 * EI / L_BEAM**3  # w L^3 / EI = 0.01: linear
    exact = w0 * L_BEAM**4 / (8 * EI)
    err400 = -_cantilever_tip(400, w0)[0] / exact - 1
    err200 = -_cantilever_tip(200, w0)[0] / exact - 1
    assert abs(err400) < 0.01
    assert err200 / err400 == pytest.approx(2.0, rel=0.05)  # first order: the discretisation, not a bug


def _elastica_tip(w0):
    """The exact nonlinear cantilever under a uniform load, solved with solve_bvp:
    EI psi'' = -w (L - s) cos psi, psi(0) = 0, psi'(L) = 0 (psi the droop angle), and the
    tip (along, down) = (int cos psi, int sin psi)."""
    lam = w0 / EI

    def f(s, y):
        return np.vstack([y[1], -lam * (L_BEAM - s) * np.cos(y[0]), np.cos(y[0]), np.sin(y[0])])

    def bc(ya, yb):
        return np.array([ya[0], yb[1], ya[2], ya[3]])

    s = np.linspace(0, L_BEAM, 200)
    y0 = np.zeros((4, s.size))
    y0[2] = s
    sol = solve_bvp(f, bc, s, y0, tol=1e-10, max_nodes=100000)
    assert sol.status == 0
    return sol.y[2, -1], sol.y[3, -1]


def test_large_deflection_elastica_under_self_weight():
    """w L^3 / EI = 10 (the tip drops by 70 % of L): the chain's tip within 1 % of L of the
    elastica's at 200 segments (0.5 % there; 1.3 % at 50)."""
    w0 = 10.0 * EI / L_BEAM**3
    along, down = _elastica_tip(w0)
    assert down > 0.6 * L_BEAM  # truly large
    tip = _cantilever_tip(200, w0)
    assert math.hypot(tip[2] - along, -tip[0] - down) < 0.01 * L_BEAM


# ------------------------------------------------------------------ replay and files
def _two_link_design(weight=(0.0, 0.0, 0.0)):
    from mcr_opt.replay.chain import ChainDesign

    i_bend = math.pi * (2e-3) ** 4 / 64
    k = np.array([500e3 * i_bend, 500e3 * i_bend, 10000e3 * 2 * i_bend]) / 10e-3
    m_link = 100e3 * math.pi * ((2e-3) ** 2 - (1e-3) ** 2) / 4 * 10e-3
    moments = np.array([[0.0, 0.0, m_link], [m_link * 0.6, 0.0, m_link * 0.8]])
    return ChainDesign(10e-3, np.tile(k, (2, 1)), moments, weight_N_per_m=np.asarray(weight, dtype=float))


ROWS = [(1e-3 * i, np.array([4e-3 * i / 20, 0.0, 1e-3])) for i in range(1, 21)]
WEIGHT = Environment((-9.81, 0.0, 0.0), 1870.0, 1000.0).weight_N_per_m(2e-3)


@pytest.mark.skipif(load_kernel() is None, reason="no C compiler: the structured path is not available")
def test_replay_with_gravity_same_on_both_paths(monkeypatch):
    """The structured (rank-5 kernel) and the dense replay reach the same loaded equilibria,
    and the load visibly changes them."""
    import importlib

    replay_module = importlib.import_module("mcr_opt.replay.chain")
    design = _two_link_design(WEIGHT)
    structured = replay_module.replay(design, ROWS, 10)
    monkeypatch.setattr(replay_module, "load_kernel", lambda: None)
    dense = replay_module.replay(design, ROWS, 10)
    plain = replay_module.replay(_two_link_design(), ROWS, 10)
    for a, b in zip(structured.frames, dense.frames):
        assert np.max(np.abs(a.joint_angles_rad - b.joint_angles_rad)) < 1e-12
        assert a.min_hessian_eig == pytest.approx(b.min_hessian_eig, rel=1e-8, abs=1e-12)
        assert a.stable == b.stable and a.converged == b.converged
    assert structured.all_converged
    sag = np.max(np.abs(structured.frames[-1].points_m - plain.frames[-1].points_m))
    assert sag > 1e-4  # 0.1 mm and more: the load is not negligible


def test_replayed_equilibrium_has_zero_loaded_gradient():
    """Every frame's shape is an equilibrium of the loaded energy (not of the plain one)."""
    from mcr_opt.replay.chain import replay

    design = _two_link_design(WEIGHT)
    result = replay(design, ROWS, 10)
    f = result.frames[-1]
    n = len(f.joint_angles_rad)
    l = 1e-3
    k = np.repeat(design.joint_stiffness, 10, axis=0)[-n:] * 10
    m = np.repeat(design.moments_body_Am2, 10, axis=0)[-n:] / 10
    B = f.field_T
    gravity = (model.gravity_moments(np.full(n, l)), WEIGHT)
    _, g, _ = model.energy_derivatives(f.joint_angles_rad, k, m, B, gravity=gravity)
    _, g0, _ = model.energy_derivatives(f.joint_angles_rad, k, m, B)
    assert np.max(np.abs(g)) < 1e-9 * design.k_bar and np.max(np.abs(g0)) > 1e-3 * design.k_bar


def _problem_text(env: str) -> str:
    return braided_problem("g", [(0, 0, 0), (0, 30, 0)], increment_mm=5,
                           tail='[solver]\nformulation = "residual"\nstarts = 1\n' + env)


ENV_CASES = [
    ("gravity_shape", "environment.gravity_m_per_s2", "gravity_m_per_s2 = [0, -9.81]"),
    ("gravity_text", "environment.gravity_m_per_s2", 'gravity_m_per_s2 = [0, "down", 0]'),
    ("gravity_huge", "environment.gravity_m_per_s2", "gravity_m_per_s2 = [0, 0, -9810]"),
    ("robot_density", "environment.robot_density_kg_per_m3", "robot_density_kg_per_m3 = 0"),
    ("fluid_density", "environment.fluid_density_kg_per_m3", "fluid_density_kg_per_m3 = -1"),
    ("unknown", "environment.density", "density = 1000"),
]


@pytest.mark.parametrize("label,key,line", ENV_CASES, ids=[c[0] for c in ENV_CASES])
def test_bad_environment_exits_2_naming_key(capsys, tmp_path, label, key, line):
    from mcr_opt.cli import main

    prob = tmp_path / "p.toml"
    prob.write_text(_problem_text(f"[environment]\n{line}\n"))
    out = tmp_path / "out"
    code = main(["solve", str(prob), "-o", str(out), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "p.toml" in err[0] and key in err[0] and "Traceback" not in err[0]
    assert not out.exists()


def test_environment_defaults_and_reading(tmp_path):
    from mcr_opt.problem_reader import load_problem

    (tmp_path / "none.toml").write_text(_problem_text(""))
    (tmp_path / "air.toml").write_text(_problem_text("[environment]\ngravity_m_per_s2 = [0, 0, 9.81]\n"))
    assert not load_problem(tmp_path / "none.toml").environment.active
    air = load_problem(tmp_path / "air.toml").environment
    assert air == Environment((0.0, 0.0, 9.81), ROBOT_DENSITY, 0.0)


def test_solution_carries_environment_and_simulate_replays_with_it(capsys, tmp_path):
    """solve writes the problem's environment into the solution; simulate replays with it
    (and --environment FILE.toml replaces it); a solution without one replays as before."""
    import json

    from mcr_opt.cli import main
    from mcr_opt.replay.chain import replay

    design = _two_link_design()
    doc = {"format": "mcr-opt/solution", "version": 1, "problem": "two-link",
           "robot": {"n_links": 2, "link_length_m": 10e-3, "diameter_m": 2e-3,
                     "joint_stiffness_Nm_per_rad": design.joint_stiffness.tolist(),
                     "magnetization_Am2": design.moments_body_Am2.tolist()},
           "path": {"link_points_m": [[0, 0, 0], [0, 0, 0.01], [0, 0, 0.02]]},
           "schedule": [{"insertion_m": s, "field_T": B.tolist()} for s, B in ROWS]}
    plain_path = tmp_path / "plain.json"
    plain_path.write_text(json.dumps(doc))
    env = Environment((-9.81, 0.0, 0.0), 1870.0, 1000.0)
    loaded_path = tmp_path / "loaded.json"
    loaded_path.write_text(json.dumps({**doc, "environment": env.to_json()}))
    env_file = tmp_path / "env.toml"
    env_file.write_text("[environment]\ngravity_m_per_s2 = [-9.81, 0, 0]\nfluid_density_kg_per_m3 = 1000\n")
    path_pts = doc["path"]["link_points_m"]
    expected_plain = replay(design, ROWS, 10, path_pts)
    expected_loaded = replay(_two_link_design(WEIGHT), ROWS, 10, path_pts)
    for sol, extra, expected in ((plain_path, [], expected_plain), (loaded_path, [], expected_loaded),
                                 (plain_path, ["--environment", env_file], expected_loaded)):
        out = tmp_path / f"sim{len(list(tmp_path.iterdir()))}.json"
        code = main(["simulate", str(sol), "-o", str(out), *map(str, extra)])
        capsys.readouterr()
        assert code == 0
        frames = json.loads(out.read_text())["frames"]
        for f, e in zip(frames, expected.frames):
            assert np.array_equal(np.array(f["joint_angles_rad"]).reshape(-1, 3), e.joint_angles_rad)
    # a bad --environment file: exit 2, one line naming it and the key
    bad = tmp_path / "bad.toml"
    bad.write_text("[environment]\nrobot_density_kg_per_m3 = -3\n")
    code = main(["simulate", str(plain_path), "-o", str(tmp_path / "x.json"), "--environment", str(bad)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "bad.toml" in err[0] and "robot_density_kg_per_m3" in err[0]
    # a solution whose environment is malformed
    broken = tmp_path / "broken.json"
    broken.write_text(json.dumps({**doc, "environment": {"gravity_m_per_s2": [0, 0, 1]}}))
    code = main(["simulate", str(broken), "-o", str(tmp_path / "y.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "environment.robot_density_kg_per_m3" in err[0]


def test_solve_writes_the_environment(capsys, tmp_path):
    import json

    from mcr_opt.cli import main

    prob = tmp_path / "p.toml"
    prob.write_text(_problem_text("[environment]\ngravity_m_per_s2 = [-9.81, 0, 0]\nfluid_density_kg_per_m3 = 1000\n"))
    out = tmp_path / "out"
    code = main(["solve", str(prob), "-o", str(out), "--no-progress", "--workers", "1"])
    capsys.readouterr()
    assert code == 0
    doc = json.loads((out / "solution.json").read_text())
    assert doc["environment"] == {"gravity_m_per_s2": [-9.81, 0.0, 0.0], "robot_density_kg_per_m3": 1870.0,
                                  "fluid_density_kg_per_m3": 1000.0}
    assert doc["robot"]["diameter_m"] == pytest.approx(2e-3)


def test_environment_none_replays_without_gravity(capsys, tmp_path):
    import json

    from mcr_opt.cli import main

    design = _two_link_design()
    doc = {"format": "mcr-opt/solution", "version": 1, "problem": "two-link",
           "robot": {"n_links": 2, "link_length_m": 10e-3, "diameter_m": 2e-3,
                     "joint_stiffness_Nm_per_rad": design.joint_stiffness.tolist(),
                     "magnetization_Am2": design.moments_body_Am2.tolist()},
           "environment": Environment((-9.81, 0.0, 0.0), 1870.0, 1000.0).to_json(),
           "path": {"link_points_m": [[0, 0, 0], [0, 0, 0.01], [0, 0, 0.02]]},
           "schedule": [{"insertion_m": s, "field_T": B.tolist()} for s, B in ROWS]}
    sol = tmp_path / "loaded.json"
    sol.write_text(json.dumps(doc))
    out = tmp_path / "sim.json"
    assert main(["simulate", str(sol), "-o", str(out), "--environment", "none"]) == 0
    capsys.readouterr()
    from mcr_opt.replay.chain import replay

    expected = replay(design, ROWS, 10, doc["path"]["link_points_m"])
    sim = json.loads(out.read_text())
    assert "environment" not in sim
    for f, e in zip(sim["frames"], expected.frames):
        assert np.array_equal(np.array(f["joint_angles_rad"]).reshape(-1, 3), e.joint_angles_rad)


def test_zero_load_through_the_gravity_path_is_the_plain_replay(tmp_path):
    """A problem without [environment] has no load at all (the plain code path, bit for bit
    the replay before gravity existed); and the rank-5 path with a zero load reaches the
    plain equilibria to 1e-12, so the added term is exactly the plain model at zero."""
    import importlib

    from mcr_opt.design.chain import chain_design
    from mcr_opt.problem_reader import load_problem

    replay_module = importlib.import_module("mcr_opt.replay.chain")
    path = tmp_path / "p.toml"
    path.write_text(_problem_text(""))
    problem = load_problem(path)
    chain = chain_design(problem, np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]]))
    assert np.array_equal(chain.weight_N_per_m, np.zeros(3))
    robot = replay_module.Replayer(chain, 10)
    assert robot.weight_base is None and robot.gravity() is None
    design = _two_link_design()
    plain = replay_module.replay(design, ROWS, 10)
    q, k_bar = plain.frames[-1].joint_angles_rad, design.k_bar
    n = len(q)
    k = np.repeat(design.joint_stiffness, 10, axis=0)[-n:] * 10
    m = np.repeat(design.moments_body_Am2, 10, axis=0)[-n:] / 10
    B = plain.frames[-1].field_T
    zero_load = (model.gravity_moments(np.full(n, 1e-3)), np.zeros(3))
    q_plain, _, _ = equilibrium(q + 0.01, k, m, B, k_bar)
    q_zero, _, _ = equilibrium(q + 0.01, k, m, B, k_bar, gravity=zero_load)
    assert np.max(np.abs(q_plain - q_zero)) < 1e-12
    assert np.max(np.abs(q_plain - q)) < 1e-9
