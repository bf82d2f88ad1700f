"""Independent physics checks of the quasi-static replay (docs/conventions.md).

The references are built here: the continuum elastica of a magnetized cantilever
(docs/findings.md, elastica; solved with scipy's solve_bvp), the buckling threshold of the discrete chain
from its Hessian at the straight pose (K - |m||B| A, A written out by hand), and
hand-computed follow-the-leader geometry and path errors.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_bvp

from mcr_opt import model
from mcr_opt.replay.chain import ChainDesign, replay

@pytest.fixture(scope="module", autouse=True)
def _single_threaded_blas():
    """One BLAS thread while this module runs.

    The replay calls eigh/cholesky on matrices of at most 3 x 100 rows; a multithreaded
    OpenBLAS on a busy machine spin-waits on them, and one 20-segment replay then takes
    about 20 s instead of 0.3 s. Restored afterwards; a no-op when the library is not the
    scipy-openblas that numpy wheels bundle.
    """
    lib = None
    try:
        import ctypes
        import glob
        import os
        libs = os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs")
        for path in glob.glob(os.path.join(libs, "libscipy_openblas*.so")):
            lib = ctypes.CDLL(path)
            before = lib.scipy_openblas_get_num_threads64_()
            lib.scipy_openblas_set_num_threads64_(1)
            break
    except (OSError, AttributeError):
        lib = None
    yield
    if lib is not None:
        lib.scipy_openblas_set_num_threads64_(before)


# --- the paper's robot (docs/conventions.md): 5 x 10 mm, d = 2 mm, 1 mm braid core, 100 kA/m ---------
N_LINKS, LINK_M = 5, 10e-3
LENGTH_M = N_LINKS * LINK_M
D, DC, MAG = 2e-3, 1e-3, 100e3
EX, EY, EZ = 500e3, 500e3, 10000e3
AREA = math.pi * (D**2 - DC**2) / 4  # magnetized annulus
I_BEND = math.pi * D**4 / 64
K_LINK = np.array([EX * I_BEND, EY * I_BEND, EZ * 2 * I_BEND]) / LINK_M  # Eq. 3
M_LINK = MAG * AREA * LINK_M  # |m| of one link
INC_M = 1e-3  # the rig's insertion increment

# --- tolerances ---------------------------------------------------------------------------
BVP_TOL = 1e-10  # solve_bvp residual tolerance: the reference is far more accurate than 1 %
ELASTICA_RTOL_20 = 0.01  # the brief: tip angle within 1 % at 20 segments per link
ONE_OVER_N_BAND = (0.7, 1.4)  # err(S1)/err(S2) / (S2/S1): "roughly like 1/N"
GEOM_ATOL_M = 1e-12  # straight chains: positions from sums of exact lengths, round-off only
EIG_RTOL = 1e-9  # eigenvalue of a Hessian computed two ways (round-off of O(n^2) sums)
GRAD_TOL_REL = 1e-8  # |dU/dq| / k_bar at a replayed frame (the replay converges to 1e-10)
TWIST_ATOL_DEG = 1e-9  # planar design in a planar field: the twist is symmetry-zero
PATH_ATOL_MM = 1e-9  # hand-computed path error vs the replay's (straight chain, exact)


def axial_design(n_links=N_LINKS, moment_dir=(0.0, 0.0, 1.0)):
    """Every link magnetized along the same body direction (axial by default)."""
    u = np.asarray(moment_dir, dtype=float)
    u = u / np.linalg.norm(u)
    return ChainDesign(LINK_M, np.tile(K_LINK, (n_links, 1)), np.tile(M_LINK * u, (n_links, 1)))


def insertion_rows(field_T, length=LENGTH_M, inc=INC_M):
    n = int(round(length / inc))
    return [(inc * i, np.asarray(field_T, dtype=float)) for i in range(1, n + 1)]


def tip_angle_xz(frame):
    """Angle of the last segment's z axis in the x-z plane, from +z toward +x [rad]."""
    R = model.chain_rotations(frame.joint_angles_rad)[-1]
    return math.atan2(R[0, 2], R[2, 2])


def elastica_tip_angle(q, phi, guess=None):
    """theta(1) of theta'' = -q sin(phi - theta), theta(0) = 0, theta'(1) = 0 (docs/findings.md, elastica).

    A continuation in q from q/20 to q keeps the solution on the branch grown from the
    straight rod (or from ``guess``, a function of s, for a post-buckled branch).
    """
    s = np.linspace(0.0, 1.0, 101)
    if guess is None:
        y = np.zeros((2, s.size))
    else:
        y = np.vstack([guess(s), np.gradient(guess(s), s)])
    sol = None
    for qq in np.linspace(q / 20, q, 20) if guess is None else [q]:
        sol = solve_bvp(lambda s_, y_: np.vstack([y_[1], -qq * np.sin(phi - y_[0])]),
                        lambda a, b: np.array([a[0], b[1]]), s, y, tol=BVP_TOL, max_nodes=100000)
        assert sol.success, sol.message
        s, y = sol.x, sol.y
    return float(sol.sol(1.0)[0])


def q_of_field(B):
    """The elastica's load parameter q = M A B L^2 / (E I) (Ey for bending about y)."""
    return MAG * AREA * B * LENGTH_M**2 / (EY * I_BEND)


# --- 1. elastica ---------------------------------------------------------------------------
ELASTICA_B_T = 2e-3  # q = 3.0: the continuum tip angle is about 56 deg
ELASTICA_S = [2, 5, 10, 20]


@pytest.fixture(scope="module")
def elastica_runs():
    design = axial_design()
    # field along +x, i.e. at phi = 90 deg to the axis; ramp it on a fully inserted robot
    ramp = [(LENGTH_M, np.array([ELASTICA_B_T * j / 4, 0.0, 0.0])) for j in range(1, 5)]
    return {S: replay(design, ramp, S, start_inserted_m=LENGTH_M) for S in ELASTICA_S}


def test_elastica_reference_is_sane():
    # small q: linear theory theta = q (s - s^2 / 2), theta(1) = q / 2
    assert elastica_tip_angle(1e-3, math.pi / 2) == pytest.approx(0.5e-3, rel=1e-3)
    ref = elastica_tip_angle(q_of_field(ELASTICA_B_T), math.pi / 2)
    assert 40 < math.degrees(ref) < 70  # large deflection, as asked


def test_elastica_convergence(elastica_runs):
    ref = elastica_tip_angle(q_of_field(ELASTICA_B_T), math.pi / 2)
    errs = []
    for S in ELASTICA_S:
        res = elastica_runs[S]
        f = res.frames[-1]
        assert f.converged and f.stable
        assert len(f.joint_angles_rad) == N_LINKS * S
        # planar bending about +y (moment along +z turned toward the field along +x)
        assert np.max(np.abs(f.joint_angles_rad[:, [0, 2]])) < 1e-9
        assert np.all(f.joint_angles_rad[:, 1] > 0)
        theta = tip_angle_xz(f)
        assert theta > 0
        errs.append((theta - ref) / ref)
    errs = np.array(errs)
    # the chain over-predicts the tip angle (docs/findings.md, elastica) and the error falls monotonically
    assert np.all(errs > 0), errs
    assert np.all(np.diff(errs) < 0), errs
    for (s1, e1), (s2, e2) in zip(zip(ELASTICA_S, errs), zip(ELASTICA_S[1:], errs[1:])):
        ratio = (e1 / e2) / (s2 / s1)
        assert ONE_OVER_N_BAND[0] < ratio < ONE_OVER_N_BAND[1], (s1, s2, ratio)
    assert errs[-1] < ELASTICA_RTOL_20, errs


def test_elastica_insert_then_ramp_matches_ramp_on_inserted():
    """The schedule 'full insertion in zero field, then the field' lands on the same shape."""
    S = 5
    design = axial_design()
    rows = insertion_rows([0, 0, 0]) + [(LENGTH_M, np.array([ELASTICA_B_T * j / 4, 0, 0])) for j in range(1, 5)]
    a = replay(design, rows, S).frames[-1]
    ramp = [(LENGTH_M, np.array([ELASTICA_B_T * j / 4, 0, 0])) for j in range(1, 5)]
    b = replay(design, ramp, S, start_inserted_m=LENGTH_M).frames[-1]
    np.testing.assert_allclose(a.joint_angles_rad, b.joint_angles_rad, atol=1e-9)


# --- 2. buckling under an opposing field -------------------------------------------------------
BUCKLE_S = 5


def straight_hessian(n, k_seg, m_seg, B):
    """Hessian of U at q = 0 for m along +z, B along -z, by hand.

    With a pitch-only chain, link i points at phi_i = sum_{j<=i} q_j and
    U = 1/2 sum k q^2 + |m||B| sum_i cos(phi_i), so d2U/dq_j dq_l at 0 is
    k delta_jl - |m||B| #{i : i >= max(j, l)} = k delta - |m||B| (n - max(j, l)).
    The same holds for roll (qx); twist does not move m (kz alone); no cross terms.
    """
    j = np.arange(n)
    A = n - np.maximum.outer(j, j)
    H = np.zeros((3 * n, 3 * n))
    for a in range(2):
        H[a::3, a::3] = np.diag(np.full(n, k_seg[a])) - m_seg * B * A
    H[2::3, 2::3] = np.diag(np.full(n, k_seg[2]))
    return H, A


def chain_critical_field(S):
    """The field at which K - |m||B| A (bending block) loses definiteness, segments of 1/S."""
    n = N_LINKS * S
    _, A = straight_hessian(n, K_LINK * S, M_LINK / S, 0.0)
    return (K_LINK[0] * S) / (M_LINK / S) / np.linalg.eigvalsh(A)[-1]


def test_continuum_and_chain_buckling_thresholds():
    # continuum, phi = pi: theta'' = -q sin(theta), linearised theta'' + q theta = 0 with
    # theta(0) = 0, theta'(1) = 0 -> theta = sin(sqrt(q) s), cos(sqrt(q)) = 0, q_c = (pi/2)^2
    q_c = (math.pi / 2) ** 2
    # the same from the linearised BVP: sin(sqrt(q) s) satisfies both ends only at q_c
    assert abs(math.cos(math.sqrt(q_c))) < 1e-15
    # the discrete chain buckles earlier and converges to q_c from below as segments grow
    ratios = [q_of_field(chain_critical_field(S)) / q_c for S in (1, 2, 5, 10, 50)]
    assert np.all(np.diff(ratios) > 0) and ratios[-1] < 1.0
    assert ratios[-1] > 0.99
    # and the code's Hessian at the straight pose is that known matrix
    n = N_LINKS * BUCKLE_S
    B = 1.7e-3
    H_hand, _ = straight_hessian(n, K_LINK * BUCKLE_S, M_LINK / BUCKLE_S, B)
    _, _, H = model.energy_derivatives(np.zeros((n, 3)), np.tile(K_LINK * BUCKLE_S, (n, 1)),
                                       np.tile([0, 0, M_LINK / BUCKLE_S], (n, 1)), [0, 0, -B])
    np.testing.assert_allclose(H, H_hand, rtol=0, atol=1e-12 * np.max(np.abs(H_hand)))


def _ramp(B_final, rows=4):
    return [(LENGTH_M, np.array([0.0, 0.0, -B_final * j / rows])) for j in range(1, rows + 1)]


def test_below_buckling_threshold_stays_straight_and_stable():
    S = BUCKLE_S
    Bc = chain_critical_field(S)
    design = axial_design()
    res = replay(design, _ramp(0.8 * Bc), S, start_inserted_m=LENGTH_M)
    n = N_LINKS * S
    for f in res.frames:
        assert f.stable and f.converged
        np.testing.assert_allclose(f.joint_angles_rad, 0.0, atol=1e-12)
        B = -f.field_T[2]
        H_hand, _ = straight_hessian(n, K_LINK * S, M_LINK / S, B)
        expected = np.linalg.eigvalsh(H_hand)[0] / K_LINK[0]  # k_bar = mean(kx, ky) = kx
        assert f.min_hessian_eig == pytest.approx(expected, rel=EIG_RTOL)
        assert f.min_hessian_eig > 0
    # lambda_min(S k I - (m/S) B A) = S k - (m/S) B lambda_max(A) = S k (1 - B/Bc):
    # at 0.8 Bc that is S * 0.2 in units of k_bar = kx
    assert res.frames[-1].min_hessian_eig == pytest.approx(S * 0.2, rel=1e-6)
    assert res.stable_throughout


def test_beyond_buckling_threshold_the_replay_buckles_to_a_stable_shape():
    """equilibrium() documents: the nearest *stable* minimum; saddles are escaped."""
    S = BUCKLE_S
    Bc = chain_critical_field(S)
    n = N_LINKS * S
    k = np.tile(K_LINK * S, (n, 1))
    m = np.tile([0.0, 0.0, M_LINK / S], (n, 1))
    B_final = 1.3 * Bc
    B_vec = np.array([0.0, 0.0, -B_final])
    # the straight pose beyond threshold: an equilibrium (grad 0) with an indefinite Hessian
    U0, g0, H0 = model.energy_derivatives(np.zeros((n, 3)), k, m, B_vec)
    assert np.max(np.abs(g0)) == 0.0
    min_eig_straight = np.linalg.eigvalsh(H0)[0] / K_LINK[0]
    assert min_eig_straight < 0
    assert min_eig_straight == pytest.approx(S * (1 - 1.3), rel=1e-6)

    res = replay(axial_design(), _ramp(B_final), S, start_inserted_m=LENGTH_M)
    f = res.frames[-1]
    assert f.converged and f.stable and f.min_hessian_eig > 0
    q = f.joint_angles_rad
    U, g, H = model.energy_derivatives(q, k, m, B_vec)
    assert np.max(np.abs(g)) / K_LINK[0] < GRAD_TOL_REL  # an equilibrium
    assert np.linalg.eigvalsh(H)[0] / K_LINK[0] == pytest.approx(f.min_hessian_eig, rel=1e-6)
    assert U < U0  # lower than the straight saddle
    tip_dev = math.degrees(math.acos(np.clip(model.chain_rotations(q)[-1][2, 2], -1, 1)))
    assert tip_dev > 30  # really buckled, not a numerical wobble
    # a planar buckle: every point lies in one plane through the base axis
    pts = f.points_m
    normal = np.cross([0, 0, 1.0], pts[-1])
    normal /= np.linalg.norm(normal)
    assert np.max(np.abs(pts @ normal)) < 1e-9
    # the frames below threshold stay straight
    for fr in res.frames:
        if -fr.field_T[2] < Bc * (1 - 1e-9):
            np.testing.assert_allclose(fr.joint_angles_rad, 0.0, atol=1e-12)


def test_buckled_shape_against_postbuckled_elastica():
    """Far beyond threshold, the buckled tip angle tends to the post-buckled elastica."""
    S = 10
    q_c = (math.pi / 2) ** 2
    B = 2 * q_c / q_of_field(1.0)  # q = 2 q_c
    ref = elastica_tip_angle(2 * q_c, math.pi, guess=lambda s: 1.5 * np.sin(math.pi * s / 2))
    assert 90 < math.degrees(ref) < 180
    res = replay(axial_design(), _ramp(B, rows=8), S, start_inserted_m=LENGTH_M)
    f = res.frames[-1]
    assert f.stable and f.converged
    tip = math.acos(np.clip(model.chain_rotations(f.joint_angles_rad)[-1][2, 2], -1, 1))
    # the chain over-predicts with an O(1/N) error; a few per cent at 50 segments
    assert tip == pytest.approx(ref, rel=0.03)


# --- 3. follow-the-leader mechanics ------------------------------------------------------------
def test_zero_field_insertion_is_straight():
    S = 10
    design = axial_design()
    rows = insertion_rows([0, 0, 0])
    res = replay(design, rows, S)
    assert len(res.frames) == len(rows)
    for i, (row, f) in enumerate(zip(rows, res.frames), start=1):
        assert f.insertion_m == pytest.approx(row[0], abs=1e-15)
        assert len(f.joint_angles_rad) == i  # one 1 mm segment per 1 mm increment
        np.testing.assert_array_equal(f.joint_angles_rad, 0.0)
        expected = np.column_stack([np.zeros(i + 1), np.zeros(i + 1), INC_M * np.arange(i + 1)])
        np.testing.assert_allclose(f.points_m, expected, atol=GEOM_ATOL_M)
        # Hessian = diag(S k): smallest is S kx, over k_bar = kx
        assert f.min_hessian_eig == pytest.approx(S * min(K_LINK) / K_LINK[0], rel=1e-12)
        assert f.stable and f.converged
    assert res.stable_throughout and res.all_converged


def test_schedule_beyond_robot_length_raises():
    rows = insertion_rows([0, 0, 0]) + [(LENGTH_M + INC_M, np.zeros(3))]
    with pytest.raises(ValueError):
        replay(axial_design(), rows, 2)


def test_constant_insertion_field_ramp_keeps_insertion():
    rows = insertion_rows([0, 0, 0], length=0.02) + [(0.02, np.array([0.5e-3 * j, 0, 0])) for j in range(1, 5)]
    res = replay(axial_design(), rows, 5)
    assert len(res.frames) == len(rows)
    for f in res.frames[20:]:
        assert f.insertion_m == pytest.approx(0.02, abs=1e-15)
        assert len(f.joint_angles_rad) == 10
        np.testing.assert_allclose(np.linalg.norm(np.diff(f.points_m, axis=0), axis=1).sum(), 0.02, atol=1e-12)
    tips = [tip_angle_xz(f) for f in res.frames[20:]]
    assert np.all(np.diff(tips) > 0)  # the field grows, so does the bend


PARTIAL_B_T = 1e-3


@pytest.fixture(scope="module")
def partial_runs():
    design = axial_design()
    rows = insertion_rows([PARTIAL_B_T, 0, 0])
    return {S: replay(design, rows, S) for S in (3, 10)}


def test_partial_segments_zero_field():
    S = 3  # 3.33 mm segments, 1 mm increments: most frames end on a partial segment
    res = replay(axial_design(), insertion_rows([0, 0, 0]), S)
    for i, f in enumerate(res.frames, start=1):
        s = INC_M * i
        assert f.insertion_m == pytest.approx(s, abs=1e-15)
        assert len(f.joint_angles_rad) == math.ceil(s / (LINK_M / S) - 1e-9)
        np.testing.assert_allclose(f.points_m[-1], [0, 0, s], atol=GEOM_ATOL_M)
        np.testing.assert_allclose(f.points_m[1:, :2], 0.0, atol=GEOM_ATOL_M)


def test_partial_segments_are_continuous(partial_runs):
    coarse, fine = partial_runs[3], partial_runs[10]
    for f in coarse.frames:
        # the free chain's arc length is the insertion, partial base segment included
        assert np.linalg.norm(np.diff(f.points_m, axis=0), axis=1).sum() == pytest.approx(f.insertion_m, abs=1e-12)
        assert f.stable and f.converged
    tip_c = np.array([f.points_m[-1] for f in coarse.frames])
    tip_f = np.array([f.points_m[-1] for f in fine.frames])
    step_c = np.linalg.norm(np.diff(tip_c, axis=0), axis=1)
    step_f = np.linalg.norm(np.diff(tip_f, axis=0), axis=1)
    # the tip advances by about one increment per row: no jump, no stall
    assert np.all(step_c > 0.99 * INC_M) and np.all(step_c < 1.5 * INC_M)
    # and partial-segment rows are no rougher than the whole-segment replay: the tip
    # step differs from the 1 mm segment chain's by a small fraction of the increment
    assert np.max(np.abs(step_c - step_f)) < 0.1 * INC_M
    # re-cutting the partial base segment leaves only a small sawtooth on the tip step
    # (about 60 um at 50 mm here, from the joint positions moving with the cut), far
    # below the increment; whole segments (S = 10) are smooth to a few um
    assert np.max(np.abs(np.diff(step_c))) < 0.1 * INC_M
    assert np.max(np.abs(np.diff(step_f))) < 0.01 * INC_M
    # tip angle grows smoothly with insertion (the lever arm grows): no reversals
    ang = np.array([tip_angle_xz(f) for f in coarse.frames])
    assert np.all(np.diff(ang) > 0)


def test_base_frame_rotation_and_origin():
    """World field and points go through base_rotation / base_origin_m consistently."""
    c, s = math.cos(0.7), math.sin(0.7)
    R0 = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    origin = np.array([0.01, -0.02, 0.03])
    base = axial_design(n_links=2)
    moved = ChainDesign(base.link_length_m, base.joint_stiffness, base.moments_body_Am2, R0, origin)
    B_world = np.array([1.5e-3, -0.5e-3, 0.3e-3])
    rows_w = insertion_rows(B_world, length=0.02)
    rows_b = insertion_rows(R0.T @ B_world, length=0.02)
    a = replay(moved, rows_w, 4).frames
    b = replay(base, rows_b, 4).frames
    for fa, fb in zip(a, b):
        np.testing.assert_allclose(fa.joint_angles_rad, fb.joint_angles_rad, atol=1e-10)
        np.testing.assert_allclose(fa.points_m, origin + fb.points_m @ R0.T, atol=1e-12)
        np.testing.assert_allclose(fa.field_T, B_world, atol=0)


# --- 4. path metric ----------------------------------------------------------------------------
def test_path_error_zero_for_matching_straight_path():
    n = 3
    path = np.column_stack([np.zeros(n + 1), np.zeros(n + 1), LINK_M * np.arange(n + 1)])
    res = replay(axial_design(n), insertion_rows([0, 0, 0], length=n * LINK_M), 10, path_points_m=path)
    assert res.step_mean_error_mm == pytest.approx([0.0, 0.0, 0.0], abs=PATH_ATOL_MM)
    assert res.mean_spatial_error_mm == pytest.approx(0.0, abs=PATH_ATOL_MM)


def test_path_error_straight_robot_vs_bent_path():
    n = 3
    l_mm = LINK_M * 1e3
    # path: one link up +z, then two links along +x (a right angle at the first link end)
    path = np.array([[0, 0, 0], [0, 0, LINK_M], [LINK_M, 0, LINK_M], [2 * LINK_M, 0, LINK_M]])
    res = replay(axial_design(n), insertion_rows([0, 0, 0], length=n * LINK_M), 10, path_points_m=path)
    # the straight robot's link ends are (0, 0, j l); distances to the path points:
    # j = 1: 0; j = 2: |(-l, 0, l)| = sqrt(2) l; j = 3: |(-2l, 0, 2l)| = 2 sqrt(2) l
    d = [0.0, math.sqrt(2) * l_mm, 2 * math.sqrt(2) * l_mm]
    step = [d[0], (d[0] + d[1]) / 2, (d[0] + d[1] + d[2]) / 3]  # t = 1, 2, 3
    assert res.step_mean_error_mm == pytest.approx(step, abs=PATH_ATOL_MM)
    assert res.mean_spatial_error_mm == pytest.approx(sum(step) / 3, abs=PATH_ATOL_MM)
    assert res.mean_spatial_error_mm == pytest.approx(math.sqrt(2) / 2 * l_mm, abs=PATH_ATOL_MM)


# --- 5. twist ----------------------------------------------------------------------------------
def test_planar_design_in_planar_field_has_no_twist():
    n = 3
    ang = np.radians([0.0, 60.0, 120.0])  # moments in the body x-z plane
    m = M_LINK * np.column_stack([np.sin(ang), np.zeros(n), np.cos(ang)])
    design = ChainDesign(LINK_M, np.tile(K_LINK, (n, 1)), m)
    rows = [(INC_M * i, np.array([5e-3 * math.cos(0.05 * i), 0.0, 5e-3 * math.sin(0.05 * i)]))
            for i in range(1, 31)]
    res = replay(design, rows, 5)
    assert res.all_converged
    assert res.max_twist_deg == pytest.approx(0.0, abs=TWIST_ATOL_DEG)
    for f in res.frames:
        np.testing.assert_allclose(f.joint_angles_rad[:, [0, 2]], 0.0, atol=1e-10)
        np.testing.assert_allclose(f.points_m[:, 1], 0.0, atol=1e-12)
    assert max(np.max(np.abs(f.joint_angles_rad[:, 1])) for f in res.frames) > 0.05  # it did bend


def test_twist_metric_of_a_nonplanar_design():
    """A moment with a body-y part in a field along x twists the chain; the metric is
    the largest |sum of qz from the base| over all frames, in degrees."""
    n = 2
    m = M_LINK * np.tile(np.array([0.0, 0.6, 0.8]), (n, 1))
    design = ChainDesign(LINK_M, np.tile(K_LINK, (n, 1)), m)
    res = replay(design, insertion_rows([3e-3, 0, 0], length=n * LINK_M), 2)
    expected = max(np.max(np.abs(np.cumsum(f.joint_angles_rad[:, 2]))) for f in res.frames)
    assert math.degrees(expected) > 1e-3
    assert res.max_twist_deg == pytest.approx(math.degrees(expected), rel=1e-12)


# --- 6. the speed-ups change no result --------------------------------------------------------
PREDICTOR_ATOL_RAD = 1e-10  # two descents to the same minimum, each to |dU/dq| / k_bar < 1e-10


@pytest.mark.parametrize("order", ["field first", "advance first"])
def test_field_step_predictor_reaches_the_same_equilibria(order, monkeypatch):
    """The continuation's tangent predictor at field sub-steps (replay.Replayer._settle)
    only saves work: without it, every frame is the same to the convergence tolerance,
    on a non-planar design whose field swings by several mT per row (several sub-steps)."""
    import importlib

    from mcr_opt.rig_conditions import RigCondition

    replay_module = importlib.import_module("mcr_opt.replay.chain")
    n = 3
    ang = np.radians([20.0, 80.0, 140.0])
    m = M_LINK * np.column_stack([np.sin(ang), 0.3 * np.ones(n), np.cos(ang)])
    design = ChainDesign(LINK_M, np.tile(K_LINK, (n, 1)), m)
    rows = [(INC_M * i, np.array([8e-3 * math.cos(0.2 * i), 3e-3 * math.sin(0.3 * i), 6e-3 * math.sin(0.2 * i)]))
            for i in range(1, 31)]
    condition = RigCondition(advance_first=order == "advance first")
    fast = replay(design, rows, 5, condition=condition)
    original_settle = replay_module.Replayer._settle
    monkeypatch.setattr(replay_module.Replayer, "_settle",
                        lambda self, B, field_step=False: original_settle(self, B, field_step=False))
    plain = replay(design, rows, 5, condition=condition)
    assert fast.all_converged and plain.all_converged
    for a, b in zip(fast.frames, plain.frames):
        np.testing.assert_allclose(a.joint_angles_rad, b.joint_angles_rad, rtol=0, atol=PREDICTOR_ATOL_RAD)
        assert a.min_hessian_eig == pytest.approx(b.min_hessian_eig, rel=1e-8, abs=1e-10)
        assert a.stable == b.stable
