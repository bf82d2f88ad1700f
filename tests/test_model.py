"""Independent physics checks of the chain model (docs/conventions.md, paper Eqs. 1-3).

Everything the code under test computes is compared with something written out here:
hand trigonometry for the kinematics, central finite differences of ``model.energy`` for
the derivatives, an explicit torque balance (J^T tau - K q, paper Eq. 2 built from Eq. 1)
for the residual, and the paper's formulas for stiffness and moment. The numpy model
(:mod:`mcr_opt.model`) and the CasADi one (:mod:`mcr_opt.model_symbolic`) are checked
against each other.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mcr_opt import model, model_symbolic
from mcr_opt.robot import Robot

# --- tolerances -------------------------------------------------------------------------
POSE_ATOL = 1e-12  # hand trigonometry vs code: only round-off of a few 3x3 products
FD_STEP_GRAD = 1e-6  # central difference on O(1) angles: truncation ~h^2 = 1e-12, round-off ~eps/h = 1e-10
GRAD_RTOL = 1e-7  # relative (max-norm) error allowed for the gradient vs that difference
FD_STEP_HESS = 1e-4  # second difference of U: truncation ~h^2 = 1e-8, round-off ~eps/h^2 = 1e-8
HESS_RTOL = 2e-5  # relative (max-norm) error allowed for the Hessian vs that difference
AD_RTOL = 1e-11  # analytic numpy vs CasADi AD: two exact derivatives, only round-off differs
EQ2_RTOL = 1e-12  # the brief: explicit J^T tau - K q vs -grad U, round-off only
SUM_RTOL = 1e-14  # energy at q = 0: a sum of 3n products in another order
PAPER_RTOL = 1e-12  # closed-form stiffness / moment: round-off of a handful of products

SIZES = [1, 2, 3, 7]  # chain sizes for the derivative checks (1 and 7 links as asked)


# --- hand-written kinematics (independent of mcr_opt.model) -------------------------------
def Rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def Ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def Rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def fk(q, l):
    """(rotations R_i, points p_0..p_n) by the recursion of docs/conventions.md, written out here."""
    q = np.asarray(q, dtype=float).reshape(-1, 3)
    R = np.eye(3)
    p = np.zeros(3)
    rots, pts = [], [p]
    for qx, qy, qz in q:
        R = R @ Rx(qx) @ Ry(qy) @ Rz(qz)
        p = p + R @ np.array([0.0, 0.0, l])
        rots.append(R)
        pts.append(p)
    return np.array(rots), np.array(pts)


def random_chain(n, seed, scale="unit"):
    """Random joint angles, stiffness, body moments and field for an n-link chain."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1.2, 1.2, (n, 3))
    if scale == "unit":  # O(1) everything: the magnetic and elastic terms compete
        k = rng.uniform(0.3, 2.0, (n, 3))
        m = rng.normal(size=(n, 3))
        B = rng.normal(size=3)
    else:  # the paper's scale: k ~ 1e-5 N m/rad, m ~ 2e-4 A m^2, B ~ 20 mT
        k = rng.uniform(0.5, 2.0, (n, 3)) * 4e-5
        m = rng.normal(size=(n, 3)) * 2e-4
        B = rng.normal(size=3) * 0.02
    return q, k, m, B


def rel_err(a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def fd_gradient(f, x, h):
    x = np.asarray(x, dtype=float).reshape(-1)
    g = np.empty_like(x)
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = h
        g[i] = (f(x + e) - f(x - e)) / (2 * h)
    return g


def fd_hessian(f, x, h):
    x = np.asarray(x, dtype=float).reshape(-1)
    n = len(x)
    H = np.empty((n, n))
    for i in range(n):
        for j in range(i, n):
            ei = np.zeros(n)
            ej = np.zeros(n)
            ei[i] = h
            ej[j] = h
            H[i, j] = H[j, i] = (f(x + ei + ej) - f(x + ei - ej) - f(x - ei + ej) + f(x - ei - ej)) / (4 * h * h)
    return H


def fd_jacobian(f, x, h):
    """Columns d f / d x_i of a vector (or array) function, central differences."""
    x = np.asarray(x, dtype=float).reshape(-1)
    cols = []
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * h))
    return np.stack(cols, axis=-1)


def ca_eval(name, q, k, m, B):
    fn = model_symbolic.chain_functions(len(np.asarray(q).reshape(-1, 3)))[name]
    return np.array(fn(np.ravel(q), np.ravel(m), np.ravel(k), np.ravel(B)), dtype=float)


# --- 1. kinematics -----------------------------------------------------------------------
L = 0.01


def test_single_link_pitch_90_ends_on_plus_x():
    pts = model.chain_points(np.radians([[0.0, 90.0, 0.0]]), L)
    # Ry(90) e_z = (sin 90, 0, cos 90) = (1, 0, 0)
    np.testing.assert_allclose(pts, [[0, 0, 0], [L, 0, 0]], atol=POSE_ATOL)


def test_single_link_roll_90_ends_on_minus_y():
    pts = model.chain_points(np.radians([[90.0, 0.0, 0.0]]), L)
    # Rx(90) e_z = (0, -sin 90, cos 90) = (0, -1, 0): the right-hand rule about +x
    np.testing.assert_allclose(pts, [[0, 0, 0], [0, -L, 0]], atol=POSE_ATOL)


def test_two_links_in_plane():
    q = np.radians([[0.0, 30.0, 0.0], [0.0, 60.0, 0.0]])
    pts = model.chain_points(q, L)
    a1, a2 = math.radians(30), math.radians(30 + 60)  # the pitch angles accumulate
    p1 = [L * math.sin(a1), 0.0, L * math.cos(a1)]
    p2 = [p1[0] + L * math.sin(a2), 0.0, p1[2] + L * math.cos(a2)]
    np.testing.assert_allclose(pts, [[0, 0, 0], p1, p2], atol=POSE_ATOL)
    np.testing.assert_allclose(p2, [L * 1.5, 0.0, L * math.sqrt(3) / 2], atol=POSE_ATOL)


def test_twist_does_not_move_the_end_but_turns_body_x():
    a = math.radians(40)
    q = np.array([[0.0, 0.0, a]])
    pts = model.chain_points(q, L)
    np.testing.assert_allclose(pts[1], [0, 0, L], atol=POSE_ATOL)
    R = model.chain_rotations(q)[0]
    np.testing.assert_allclose(R[:, 0], [math.cos(a), math.sin(a), 0.0], atol=POSE_ATOL)
    np.testing.assert_allclose(R[:, 1], [-math.sin(a), math.cos(a), 0.0], atol=POSE_ATOL)


def test_rotation_order_x_then_y_then_z():
    q = np.radians([[90.0, 90.0, 0.0]])
    R = model.chain_rotations(q)[0]
    # Rx(90) = [[1,0,0],[0,0,-1],[0,1,0]], Ry(90) = [[0,0,1],[0,1,0],[-1,0,0]]:
    # Rx Ry = [[0,0,1],[1,0,0],[0,1,0]]; the end is then at +x l.
    np.testing.assert_allclose(R, [[0, 0, 1], [1, 0, 0], [0, 1, 0]], atol=POSE_ATOL)
    pts = model.chain_points(q, L)
    np.testing.assert_allclose(pts[1], [L, 0, 0], atol=POSE_ATOL)
    # the other order, Ry Rx, would put the end at Ry(90) (0, -1, 0) l = (0, -l, 0)
    assert np.linalg.norm(pts[1] - np.array([0, -L, 0])) > L
    # and with a twist last, Rz acts in the body frame: it turns x, not z
    q2 = np.radians([[90.0, 90.0, 90.0]])
    R2 = model.chain_rotations(q2)[0]
    np.testing.assert_allclose(R2[:, 2], [1, 0, 0], atol=POSE_ATOL)
    np.testing.assert_allclose(R2[:, 0], R[:, 1], atol=POSE_ATOL)  # Rz(90) e_x = e_y


def test_base_of_chain_is_identity():
    np.testing.assert_allclose(model.chain_rotations(np.zeros((3, 3))), np.tile(np.eye(3), (3, 1, 1)), atol=0)
    # the first link's rotation is its own joint's Rx Ry Rz alone (R_(-1) = I)
    q = np.radians([[10.0, -20.0, 30.0], [5.0, 5.0, 5.0]])
    np.testing.assert_allclose(model.chain_rotations(q)[0], Rx(q[0, 0]) @ Ry(q[0, 1]) @ Rz(q[0, 2]),
                               atol=POSE_ATOL)
    np.testing.assert_allclose(model.chain_points(q, L)[0], 0.0, atol=0)


@pytest.mark.parametrize("n", SIZES)
def test_random_poses_match_the_recursion(n):
    q, *_ = random_chain(n, seed=100 + n)
    rots, pts = fk(q, L)
    np.testing.assert_allclose(model.chain_rotations(q), rots, atol=POSE_ATOL)
    np.testing.assert_allclose(model.chain_points(q, L), pts, atol=POSE_ATOL)
    ca_pts = np.array(model_symbolic.chain_functions(n)["points"](q.ravel(), np.full(n, L)), dtype=float)
    np.testing.assert_allclose(ca_pts.T, pts, atol=POSE_ATOL)


# --- 2. derivatives vs finite differences ------------------------------------------------
CASES = [(n, seed, scale) for n in SIZES for seed in (0, 1) for scale in ("unit", "paper")]


def _energy_of(k, m, B):
    return lambda x: model.energy(x.reshape(-1, 3), k, m, B)


@pytest.mark.parametrize("n,seed,scale", CASES)
def test_numpy_derivatives_vs_finite_differences(n, seed, scale):
    q, k, m, B = random_chain(n, seed, scale)
    U, g, H = model.energy_derivatives(q, k, m, B)
    f = _energy_of(k, m, B)
    assert U == pytest.approx(model.energy(q, k, m, B), rel=SUM_RTOL)
    assert rel_err(g, fd_gradient(f, q, FD_STEP_GRAD)) < GRAD_RTOL
    assert rel_err(H, fd_hessian(f, q, FD_STEP_HESS)) < HESS_RTOL
    np.testing.assert_array_equal(H, H.T)


@pytest.mark.parametrize("n,seed,scale", CASES)
def test_casadi_functions_vs_finite_differences(n, seed, scale):
    q, k, m, B = random_chain(n, seed, scale)
    f = _energy_of(k, m, B)
    U = ca_eval("energy", q, k, m, B).item()
    g = ca_eval("gradient", q, k, m, B).ravel()
    H = ca_eval("hessian", q, k, m, B)
    lam = ca_eval("residual", q, k, m, B).ravel()
    assert U == pytest.approx(model.energy(q, k, m, B), rel=1e-13)
    assert rel_err(g, fd_gradient(f, q, FD_STEP_GRAD)) < GRAD_RTOL
    assert rel_err(H, fd_hessian(f, q, FD_STEP_HESS)) < HESS_RTOL
    np.testing.assert_array_equal(lam, -g)
    # and the two exact derivatives agree to round-off
    _, g_np, H_np = model.energy_derivatives(q, k, m, B)
    assert rel_err(g_np, g) < AD_RTOL
    assert rel_err(H_np, H) < AD_RTOL


@pytest.mark.parametrize("n,seed", [(1, 0), (3, 1), (7, 2)])
def test_equilibrium_sensitivities_vs_finite_differences(n, seed):
    q, k, m, B = random_chain(n, seed)
    lengths = np.random.default_rng(seed + 50).uniform(0.5, 1.5, n)
    H, dg_dm, dg_dB, dP_dq = model.equilibrium_sensitivities(q, k, m, B, lengths)
    _, _, H_ref = model.energy_derivatives(q, k, m, B)
    np.testing.assert_allclose(H, H_ref, rtol=0, atol=1e-14 * np.max(np.abs(H_ref)))
    assert dg_dm.shape == (3 * n, 3 * n) and dg_dB.shape == (3 * n, 3) and dP_dq.shape == (n + 1, 3, 3 * n)

    grad = model_symbolic.chain_functions(n)["gradient"]  # AD gradient, differentiated numerically

    def g_of_m(mf):
        return np.array(grad(q.ravel(), mf, k.ravel(), B), dtype=float).ravel()

    def g_of_B(Bf):
        return np.array(grad(q.ravel(), m.ravel(), k.ravel(), Bf), dtype=float).ravel()

    def points_of_q(qf):
        rots = np.empty((n, 3, 3))
        R, p, pts = np.eye(3), np.zeros(3), [np.zeros(3)]
        for i, (a, b, c) in enumerate(qf.reshape(-1, 3)):
            R = R @ Rx(a) @ Ry(b) @ Rz(c)
            p = p + R[:, 2] * lengths[i]
            pts.append(p)
            rots[i] = R
        return np.array(pts)

    assert rel_err(dg_dm, fd_jacobian(g_of_m, m, FD_STEP_GRAD)) < GRAD_RTOL
    assert rel_err(dg_dB, fd_jacobian(g_of_B, B, FD_STEP_GRAD)) < GRAD_RTOL
    assert rel_err(dP_dq, fd_jacobian(points_of_q, q, FD_STEP_GRAD)) < GRAD_RTOL


# --- 3. Eq. 2 from explicit torques (Eq. 1) ------------------------------------------------
def explicit_residual(q, k, m_body, B):
    """lambda = J^T tau - K q with tau_i = (R_i m_i) x B, written out joint by joint."""
    q = np.asarray(q, dtype=float).reshape(-1, 3)
    n = len(q)
    R_prev = np.eye(3)
    axes = []  # per link: the world axes of its three elementary joints
    rots = []
    for qx, qy, qz in q:
        ax = R_prev @ np.array([1.0, 0, 0])
        ay = R_prev @ Rx(qx) @ np.array([0, 1.0, 0])
        az = R_prev @ Rx(qx) @ Ry(qy) @ np.array([0, 0, 1.0])
        axes.append((ax, ay, az))
        R_prev = R_prev @ Rx(qx) @ Ry(qy) @ Rz(qz)
        rots.append(R_prev)
    tau = [np.cross(rots[i] @ m_body[i], B) for i in range(n)]  # Eq. 1, world frame
    lam = np.zeros((n, 3))
    for j in range(n):  # joint j moves links j..n-1
        for a in range(3):
            lam[j, a] = sum(axes[j][a] @ tau[i] for i in range(j, n)) - k[j, a] * q[j, a]
    return lam.ravel()


@pytest.mark.parametrize("n,seed,scale", CASES)
def test_eq2_residual_is_minus_the_gradient(n, seed, scale):
    q, k, m, B = random_chain(n, seed, scale)
    lam = explicit_residual(q, k, m, B)
    _, g, _ = model.energy_derivatives(q, k, m, B)
    assert rel_err(-g, lam) < EQ2_RTOL
    assert rel_err(ca_eval("residual", q, k, m, B).ravel(), lam) < EQ2_RTOL


# --- 4. energy at rest, stiffness and moment of the paper's robot ------------------------------
@pytest.mark.parametrize("n", SIZES)
def test_energy_at_zero_is_minus_sum_m_dot_B(n):
    _, k, m, B = random_chain(n, seed=7, scale="paper")
    expected = -sum(float(m[i] @ B) for i in range(n))
    assert model.energy(np.zeros((n, 3)), k, m, B) == pytest.approx(expected, rel=SUM_RTOL)
    U, g, H = model.energy_derivatives(np.zeros((n, 3)), k, m, B)
    assert U == pytest.approx(expected, rel=SUM_RTOL)


def test_paper_robot_stiffness_and_moment():
    d, l, dc, M = 2e-3, 10e-3, 1e-3, 100e3
    Ex, Ey, Ez = 500e3, 500e3, 10000e3
    robot = Robot(5, l, d, dc, M, (Ex, Ey, Ez))
    i_bend = math.pi * d**4 / 64  # = 7.853981634e-13 m^4
    expected_k = [Ex * i_bend / l, Ey * i_bend / l, Ez * (math.pi * d**4 / 32) / l]
    np.testing.assert_allclose(robot.joint_stiffness, expected_k, rtol=PAPER_RTOL)
    # the numbers themselves, so that a formula slip in both places still shows
    np.testing.assert_allclose(robot.joint_stiffness, [3.92699e-5, 3.92699e-5, 1.570796e-3], rtol=1e-5)
    np.testing.assert_allclose(robot.joint_stiffness_table, np.tile(expected_k, (5, 1)), rtol=PAPER_RTOL)
    expected_m = M * math.pi * (d**2 - dc**2) / 4 * l  # = 2.356194e-3 A m^2
    assert robot.link_moment_Am2 == pytest.approx(expected_m, rel=PAPER_RTOL)
    assert robot.link_moment_Am2 == pytest.approx(2.356194e-3, rel=1e-6)
    assert robot.mean_bending_stiffness == pytest.approx(Ex * i_bend / l, rel=PAPER_RTOL)


# --- 5. the numpy model stands alone ---------------------------------------------------------
def test_numpy_model_imports_without_casadi():
    """The replay's model must not pull CasADi in (its import costs more than a replay)."""
    import subprocess
    import sys

    code = ("import sys, mcr_opt.model as m; m.energy_derivatives([[0.1, 0.2, 0.3]], [1, 1, 1], [0, 0, 1], [0, 0, 1]); "
            "assert 'casadi' not in sys.modules, 'casadi imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("n,seed", [(1, 3), (7, 4)])
def test_lower_triangle_hessian_and_gradient_only(n, seed):
    """symmetric=False (what the replay factors) has the Hessian's lower triangle, the
    same numbers; energy_gradient and supplied frames give the same U and gradient."""
    q, k, m, B = random_chain(n, seed, "paper")
    U, g, H = model.energy_derivatives(q, k, m, B)
    U2, g2, H_low = model.energy_derivatives(q, k, m, B, symmetric=False, frames=model.elementary_frames(q))
    assert U2 == U
    np.testing.assert_array_equal(g2, g)
    np.testing.assert_array_equal(np.tril(H_low), np.tril(H))
    U3, g3 = model.energy_gradient(q, k, m, B)
    assert U3 == pytest.approx(U, rel=1e-14)
    np.testing.assert_allclose(g3, g, rtol=0, atol=1e-14 * np.max(np.abs(g)))
    assert model.energy(q, k, m, B, frames=model.elementary_frames(q)) == model.energy(q, k, m, B)


# --- the Hessian's semiseparable structure and its O(n) pivots ----------------------------
PIVOT_RTOL = 1e-10  # O(n) recursion vs a dense Cholesky: round-off of a few 4x4 products per joint


def _random_chain(n, seed, scale=1.0):
    rng = np.random.default_rng(seed)
    return (rng.normal(0, 0.6, (n, 3)), rng.uniform(0.5, 2.0, (n, 3)), scale * rng.normal(0, 1, (n, 3)),
            rng.normal(0, 1, 3))


@pytest.mark.parametrize("n, seed", [(1, 0), (4, 1), (30, 2)])
def test_hessian_generators_rebuild_the_hessian(n, seed):
    q, k, m, B = _random_chain(n, seed)
    a, b, kk = model.hessian_generators(q, k, m, B)
    H_lower = np.tril(a @ b.T) + np.diag(kk)
    H = H_lower + np.tril(H_lower, -1).T
    np.testing.assert_allclose(H, model.energy_derivatives(q, k, m, B)[2], rtol=0, atol=1e-12 * np.abs(H).max())


@pytest.mark.parametrize("n, seed", [(3, 3), (30, 4)])
def test_ldl_pivots_equal_the_cholesky_diagonal_squared(n, seed):
    """Where H - mu I is positive definite, its pivots are diag(L)^2 of numpy's Cholesky."""
    q, k, m, B = _random_chain(n, seed, scale=0.3)
    H = model.energy_derivatives(q, k, m, B)[2]
    mu = np.linalg.eigvalsh(H)[0] - 0.05
    pivots = model.ldl_pivots(*model.hessian_generators(q, k, m, B), mu)
    L = np.linalg.cholesky(H - mu * np.eye(len(H)))
    np.testing.assert_allclose(pivots, np.diag(L) ** 2, rtol=PIVOT_RTOL)


@pytest.mark.parametrize("seed", range(6))
def test_negative_pivots_count_the_eigenvalues_below_mu(seed):
    """Sylvester's law of inertia: as many negative pivots as eigenvalues below mu, for
    shifts between the eigenvalues of an indefinite chain Hessian."""
    q, k, m, B = _random_chain(20, 10 + seed, scale=2.0)
    H = model.energy_derivatives(q, k, m, B)[2]
    w = np.linalg.eigvalsh(H)
    a, b, kk = model.hessian_generators(q, k, m, B)
    for mu in 0.5 * (w[:-1] + w[1:])[:: 7]:
        assert np.sum(model.ldl_pivots(a, b, kk, mu) < 0) == np.sum(w < mu)


@pytest.mark.parametrize("n, seed", [(1, 5), (6, 6)])
def test_symbolic_pivots_and_lifted_residuals_match_numpy(n, seed):
    """The CasADi recursion gives the numpy pivots, and the lifted residuals vanish at the
    numpy recursion's own (D, c, P): the stability constraints mean what they say."""
    q, k, m, B = _random_chain(n, seed, scale=0.3)
    a, b, kk = model.hessian_generators(q, k, m, B)
    mu = 0.1
    D, C, P = model.ldl_recursion(a, b, kk, mu)
    args = (q.reshape(-1), m.reshape(-1), k.reshape(-1), B, mu)
    np.testing.assert_allclose(np.array(model_symbolic.pivot_function(n)(*args)).ravel(), D,
                               rtol=PIVOT_RTOL, atol=PIVOT_RTOL)
    packed = np.array([[Pe[i, j] for i, j in model_symbolic.PACKED] for Pe in P[1:]]).reshape(-1)
    residuals = np.array(model_symbolic.lifted_pivot_function(n)(*args, D, C.reshape(-1), packed)).ravel()
    assert np.max(np.abs(residuals)) < 1e-12 * max(1.0, np.abs(D).max())


def test_the_one_rotation_helper_against_scipy():
    """model.rotation_vector_matrix is scipy's rotation vector; smallest_rotation takes a to
    b by the angle between them, about their normal (a half turn for b = -a)."""
    from scipy.spatial.transform import Rotation

    from mcr_opt.model import rotation_vector_matrix, skew, smallest_rotation

    rng = np.random.default_rng(3)
    for w in [*rng.normal(size=(5, 3)), np.zeros(3), np.array([1e-14, 0, 0])]:
        assert np.allclose(rotation_vector_matrix(w), Rotation.from_rotvec(w).as_matrix(), atol=1e-12)
    a, b = rng.normal(size=3), rng.normal(size=3)
    assert np.allclose(skew(a) @ b, np.cross(a, b))
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    R = smallest_rotation(a, b)
    assert np.allclose(R @ a, b) and np.allclose(R.T @ R, np.eye(3))
    angle = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    assert angle == pytest.approx(np.degrees(np.arccos(a @ b)))
    half = smallest_rotation(a, -a)
    assert np.allclose(half @ a, -a) and np.isclose(np.linalg.det(half), 1.0)
