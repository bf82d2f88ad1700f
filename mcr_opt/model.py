"""The rigid-link chain model of docs/conventions.md in numpy: kinematics, energy, analytic derivatives.

Frames and signs: every quantity here is in the *base frame* (origin at the insertion
point, the unbent robot along +z); callers rotate the world field into it with
``B_base = R0.T @ B_world``. Joint i carries the three elementary rotations
``R_i = R_(i-1) Rx(qx) Ry(qy) Rz(qz)``; joint angles are stored as an (n, 3) array,
flattened row-major (qx0, qy0, qz0, qx1, ...).

Energy ``U(q) = 1/2 sum k q^2 - sum_i (R_i m_i) . B``; the paper's Eq. 2 residual is
``lambda = J^T tau - K q = -dU/dq``.

Gravity and buoyancy (docs/conventions.md, "Gravity"): the optional ``gravity = (n, w)``
adds ``- sum_i (R_i n_i) . w``, the potential of a distributed load w [N/m, base frame]
on the rigid links, with n_i the body-frame "moments" of :func:`gravity_moments`. It has
the magnetic term's form with a second field, so the derivatives reuse its machinery and
the Hessian's semiseparable rank grows from 4 to 5 (the two fields share the axes).

The gradient and Hessian are written out analytically (every elementary joint e rotates
everything distal to it about its world axis w_e), so the replay costs O(n^2) per
Hessian for any chain size with nothing to build. The same chain as CasADi expressions
(automatic differentiation, for the NLPs) is :mod:`mcr_opt.model_symbolic`; it is kept
apart because importing CasADi costs more than a whole replay, and the replay, the rig
and the planner need only this module. The tests check the two against each other and
against finite differences.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


def rot(axis: int, angle: float) -> np.ndarray:
    """Elementary rotation about body axis 0 (x), 1 (y) or 2 (z)."""
    c, s = np.cos(angle), np.sin(angle)
    if axis == 0:
        return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])
    if axis == 1:
        return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _joint_rotations(q: np.ndarray):
    """Per joint J = Rx(a) Ry(b) Rz(c) and the y and z axes of the joint's intermediate
    frames, Rx e_y and Rx Ry e_z: (n, 3, 3), (n, 3), (n, 3).

    Written out entry by entry into preallocated arrays: the arithmetic is a few hundred
    flops, and numpy's per-call overhead (np.stack, batched 3x3 products) is what costs.
    Rx Ry has rows (cb, 0, sb), (sa sb, ca, -sa cb), (-ca sb, sa, ca cb); its columns 1
    and 2 are Rx e_y and Rx Ry e_z, and J = (Rx Ry) Rz mixes its columns 0 and 1.
    """
    c, s = np.cos(q), np.sin(q)
    ca, cb, cc = c[:, 0], c[:, 1], c[:, 2]
    sa, sb, sc = s[:, 0], s[:, 1], s[:, 2]
    n = len(q)
    P = np.empty((n, 3, 3))  # Rx Ry
    P[:, 0, 0] = cb
    P[:, 0, 1] = 0.0
    P[:, 0, 2] = sb
    P[:, 1, 0] = sa * sb
    P[:, 1, 1] = ca
    P[:, 1, 2] = -sa * cb
    P[:, 2, 0] = -ca * sb
    P[:, 2, 1] = sa
    P[:, 2, 2] = ca * cb
    J = np.empty((n, 3, 3))
    p0, p1 = P[:, :, 0], P[:, :, 1]
    J[:, :, 0] = p0 * cc[:, None] + p1 * sc[:, None]
    J[:, :, 1] = p1 * cc[:, None] - p0 * sc[:, None]
    J[:, :, 2] = P[:, :, 2]
    return J, p1, P[:, :, 2]


def _prefix_product(J: np.ndarray) -> np.ndarray:
    """R_i = J_0 J_1 ... J_i as an inclusive prefix product in log2(n) batched passes
    (Hillis-Steele; the earlier factor stays on the left, since rotations do not commute)."""
    rots = J.copy()
    n, shift = len(J), 1
    while shift < n:
        rots[shift:] = rots[:-shift] @ rots[shift:]
        shift *= 2
    return rots


def chain_rotations(q: np.ndarray) -> np.ndarray:
    """Link rotations R_i (base <- body i), shape (n, 3, 3), for joint angles (n, 3)."""
    q = np.asarray(q, dtype=float).reshape(-1, 3)
    return _prefix_product(_joint_rotations(q)[0])


def chain_points(q: np.ndarray, lengths) -> np.ndarray:
    """Origin and every link end, shape (n+1, 3), for joint angles (n, 3)."""
    return points_from_rotations(chain_rotations(q), lengths)


def points_from_rotations(rots: np.ndarray, lengths) -> np.ndarray:
    """:func:`chain_points` from the link rotations (n, 3, 3), for callers that have them."""
    lengths = np.broadcast_to(np.asarray(lengths, dtype=float), (len(rots),))
    pts = np.zeros((len(rots) + 1, 3))
    np.cumsum(rots[:, :, 2] * lengths[:, None], axis=0, out=pts[1:])
    return pts


def polyline_point(points: np.ndarray, link_length: float, arc: float) -> np.ndarray:
    """The point at arc length ``arc`` along the polyline through equally spaced points."""
    i = min(int(arc // link_length), len(points) - 2)
    frac = (arc - i * link_length) / link_length
    return points[i] + frac * (points[i + 1] - points[i])


def elementary_frames(q: np.ndarray):
    """World axes w_e (3n, 3) of the elementary joints and link rotations (n, 3, 3).

    The axis of elementary rotation a of joint i is body axis a of the frame *before*
    it turns: R_(i-1) e_x, R_(i-1) Rx e_y, R_(i-1) Rx Ry e_z.
    """
    q = np.asarray(q, dtype=float).reshape(-1, 3)
    n = len(q)
    J, ax_y, ax_z = _joint_rotations(q)
    rots = _prefix_product(J)
    # local axes as columns [e_x, Rx e_y, Rx Ry e_z]; R_(i-1) @ local gives them in the world
    local = np.empty((n, 3, 3))
    local[:, :, 0] = (1.0, 0.0, 0.0)
    local[:, :, 1] = ax_y
    local[:, :, 2] = ax_z
    world = np.empty((n, 3, 3))
    world[0] = local[0]
    world[1:] = rots[:-1] @ local[1:]
    return world.transpose(0, 2, 1).reshape(3 * n, 3), rots



def _cross(a, b):
    """Row-wise cross product of (n,3) arrays (or one (3,) operand): np.cross without its
    axis handling, which costs more than the arithmetic on these small arrays."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


@lru_cache(maxsize=None)
def _lower_mask(n: int) -> np.ndarray:
    return np.tril(np.ones((n, n), dtype=bool))


def gravity_moments(lengths) -> np.ndarray:
    """The body-frame "moments" n_i (n, 3) [m^2] of a uniform load per unit length on a
    chain of rigid links of these lengths (base first).

    A rigid link's distributed weight acts at its midpoint (exactly, for its potential),
    so with w the load per unit length, sum_i w l_i . c_i over the link centres
    c_i = sum_(j<i) R_j e_z l_j + R_i e_z l_i / 2 regroups per link j into
    (R_j n_j) . w with n_j = l_j (sum_(i>j) l_i + l_j / 2) e_z: the link's lever arm
    times the load it carries, its own half included.
    """
    l = np.asarray(lengths, dtype=float).reshape(-1)
    beyond = np.cumsum(l[::-1])[::-1] - l  # sum_(i>j) l_i
    n = np.zeros((len(l), 3))
    n[:, 2] = l * (beyond + 0.5 * l)
    return n


def _frames_for(q, frames, gravity):
    """The frames the gravity term needs too (computed once where the caller has none)."""
    return elementary_frames(q) if gravity is not None and frames is None else frames


def energy(q, k, m_body, B, frames=None, gravity=None) -> float:
    """U(q) for joint angles (n,3), stiffness (n,3), body moments (n,3), base-frame field.

    ``frames``: ``elementary_frames(q)`` if the caller has it already (the same numbers
    either way; see :func:`energy_derivatives`). ``gravity``: (n_body (n,3), w (3,)) of
    the module docstring, or None.
    """
    q = np.asarray(q, dtype=float).reshape(-1, 3)
    rots = chain_rotations(q) if frames is None else frames[1]
    m = np.asarray(m_body, dtype=float).reshape(-1, 3)
    # sum_i (R_i m_i) . B = sum_i m_i . (R_i^T B)
    U = float(0.5 * np.sum(np.asarray(k).reshape(-1, 3) * q**2) - np.sum((np.asarray(B, dtype=float) @ rots) * m))
    if gravity is not None:
        n_body, w = gravity
        U -= float(np.sum((np.asarray(w, dtype=float) @ rots) * np.asarray(n_body, dtype=float).reshape(-1, 3)))
    return U


def _moment_terms(q, m_body, B, frames=None):
    """axes w_e (3n,3), distal moment sums M_e (3n,3), magnetic torques tau_e, sum m.B."""
    axes, rots = elementary_frames(q) if frames is None else frames
    m_world = (rots @ np.asarray(m_body, dtype=float).reshape(-1, 3, 1))[:, :, 0]
    distal = np.cumsum(m_world[::-1], axis=0)[::-1]  # sum over links i' >= i
    M = np.repeat(distal, 3, axis=0)  # the same for the three joints of a link
    # tau_e = w_e . (M_e x B); row-wise, M x B = M @ [B]x (one product, no np.cross)
    tau = np.einsum("ej,ej->e", axes, M @ _skew(B))
    return axes, M, tau, float(distal[0] @ B)


def skew(b) -> np.ndarray:
    """[b]x with [b]x a = b x a; row-wise, a x b = a @ [b]x."""
    b = np.asarray(b, dtype=float)
    return np.array([[0.0, -b[2], b[1]], [b[2], 0.0, -b[0]], [-b[1], b[0], 0.0]])


_skew = skew  # the model's own name for it


def rotation_vector_matrix(w) -> np.ndarray:
    """exp([w]x): the rotation by |w| about w (Rodrigues); the package's one axis-angle
    rotation (the closed loop's base pose, the planner's transport, the tray)."""
    w = np.asarray(w, dtype=float)
    a = float(np.linalg.norm(w))
    K = skew(w)
    if a < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + np.sin(a) / a * K + (1.0 - np.cos(a)) / a**2 * (K @ K)


def smallest_rotation(a, b) -> np.ndarray:
    """The smallest rotation taking unit vector a to unit vector b (a half turn about an
    axis normal to a when b = -a)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    s = float(np.linalg.norm(v))
    if s < 1e-15:
        if c > 0:
            return np.eye(3)
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    return rotation_vector_matrix(v / s * np.arctan2(s, c))


def _generators(axes, M, B, N=None, w=None):
    """The rank-4 generators (a, b), each (3n, 4), of the Hessian's magnetic part:
    -d tau_e / d q_f = a_e . b_f for f <= e (see :func:`energy_derivatives`). Built
    contiguous, then joined: cheaper than writing into column slices.

    With the gravity term's distal sums N and load w, rank 5: the two fields' parts
    share b's first three components (the axes), so
    a_e = (a3(M, B) + a3(N, w), -w_e . M_e, -w_e . N_e), b_f = (w_f, w_f . B, w_f . w)."""
    wb = axes @ B
    wm = np.einsum("ej,ej->e", axes, M)
    a3 = np.multiply.outer(wm, B)
    a3 += (M @ B)[:, None] * axes
    a3 -= M * wb[:, None]
    if N is None:
        return np.concatenate((a3, -wm[:, None]), axis=1), np.concatenate((axes, wb[:, None]), axis=1)
    ww = axes @ w
    wn = np.einsum("ej,ej->e", axes, N)
    a3 += np.multiply.outer(wn, w)
    a3 += (N @ w)[:, None] * axes
    a3 -= N * ww[:, None]
    return (np.concatenate((a3, -wm[:, None], -wn[:, None]), axis=1),
            np.concatenate((axes, wb[:, None], ww[:, None]), axis=1))


def _gravity_terms(q, gravity, frames):
    """(N, tau, n . w) of the gravity term (the magnetic machinery with (n, w)), or Nones."""
    if gravity is None:
        return None, None, 0.0
    n_body, w = gravity
    w = np.asarray(w, dtype=float)
    _, N, tau, nw = _moment_terms(q, n_body, w, frames)
    return N, tau, nw


def hessian_generators(q, k, m_body, B, frames=None, gravity=None):
    """(a, b, k): the energy Hessian as diag(k) plus the semiseparable lower triangle
    H_ef = a_e . b_f (f <= e), mirrored; a and b are (3n, 4), or (3n, 5) with gravity."""
    q = np.asarray(q, dtype=float).reshape(-1, 3)
    B = np.asarray(B, dtype=float)
    frames = _frames_for(q, frames, gravity)
    axes, M, _, _ = _moment_terms(q, m_body, B, frames)
    N, _, _ = _gravity_terms(q, gravity, frames)
    a, b = _generators(axes, M, B, N, None if gravity is None else np.asarray(gravity[1], dtype=float))
    return a, b, np.asarray(k, dtype=float).reshape(-1)


def ldl_pivots(a, b, k, mu: float = 0.0) -> np.ndarray:
    """The LDL^T pivots of H - mu I for H = diag(k) + (a_e . b_f mirrored), in O(n).

    Eliminating the joints from the base, the multipliers of row e are L_ef = a_e . c_f,
    so everything eliminated so far is the 4x4 (rank r: r x r) matrix P = sum_f D_f c_f c_f^T:
    D_e = k_e - mu + a_e . b_e - a_e^T P a_e, c_e = (b_e - P a_e) / D_e,
    P <- P + D_e c_e c_e^T. By Sylvester's law of inertia, the number of negative pivots
    is the number of eigenvalues of H below mu, so all pivots > 0 is lambda_min > mu
    (docs/design.md). A pivot that is exactly zero is reported as zero and its row is
    left out of P (the matrix is then singular at mu).
    """
    return ldl_recursion(a, b, k, mu)[0]


def ldl_recursion(a, b, k, mu: float = 0.0):
    """(D (n,), C (n, 4), P (n, 4, 4)) of :func:`ldl_pivots`: the pivots, the multiplier
    vectors c_e and the state P_e *before* joint e (P_0 = 0): the values of the lifted
    stability constraints of :func:`mcr_opt.model_symbolic.lifted_pivot_residuals`."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    k = np.asarray(k, dtype=float).reshape(-1)
    n, r = len(k), a.shape[1]
    P = np.zeros((r, r))
    D, C, Ps = np.empty(n), np.zeros((n, r)), np.empty((n, r, r))
    for e in range(n):
        Ps[e] = P
        Pa = P @ a[e]
        D[e] = k[e] - mu + a[e] @ b[e] - a[e] @ Pa
        if D[e] != 0.0:
            C[e] = (b[e] - Pa) / D[e]
            P = P + D[e] * np.outer(C[e], C[e])
    return D, C, Ps


def energy_gradient(q, k, m_body, B, frames=None, gravity=None):
    """(U, grad) of the chain energy, without the Hessian (O(n))."""
    q = np.asarray(q, dtype=float).reshape(-1, 3)
    k = np.asarray(k, dtype=float).reshape(-1)
    B = np.asarray(B, dtype=float)
    frames = _frames_for(q, frames, gravity)
    _, _, tau, mB = _moment_terms(q, m_body, B, frames)
    qf = q.reshape(-1)
    if gravity is None:
        return 0.5 * float(k @ qf**2) - mB, k * qf - tau
    _, tau_g, nw = _gravity_terms(q, gravity, frames)
    return 0.5 * float(k @ qf**2) - mB - nw, k * qf - tau - tau_g


def energy_derivatives(q, k, m_body, B, symmetric: bool = True, frames=None, gravity=None):
    """(U, grad, Hessian) of the chain energy, analytic, flattened row-major.

    With M_e the sum of world moments distal to elementary joint e (its own link
    included) and tau_e = w_e . (M_e x B) the magnetic torque about its axis:
    grad_e = k_e q_e - tau_e, and for f <= e
    d tau_e / d q_f = w_f . (w_e x C_e) + (w_e . M_e)(w_f . B) - (w_e . w_f)(M_e . B),
    with C_e = M_e x B, so w_e x C_e = M_e (w_e . B) - B (w_e . M_e). That is one rank-4
    product a_e . b_f with a_e = (w_e x C_e - (M_e . B) w_e, w_e . M_e) and
    b_f = (w_f, w_f . B): the whole lower triangle is one small matrix product. The
    Hessian is symmetric: its upper triangle mirrors the lower one. ``symmetric=False``
    skips the mirror and returns a matrix whose *lower triangle only* is the Hessian (the
    upper holds d tau_f / d q_e for f < e, which is not it): what LAPACK's Cholesky and
    ``eigh(UPLO='L')`` read, for callers that factor it many times (the replay).
    ``frames`` is ``elementary_frames(q)`` where the caller has it already (a replay
    evaluates the same pose again at a new field, or after its line search): the
    geometry is the part of the cost that does not depend on k, m or B.
    ``gravity``: (n_body, w) of the module docstring (a second field: rank 5), or None.
    """
    q = np.asarray(q, dtype=float).reshape(-1, 3)
    k = np.asarray(k, dtype=float).reshape(-1)
    B = np.asarray(B, dtype=float)
    frames = _frames_for(q, frames, gravity)
    axes, M, tau, mB = _moment_terms(q, m_body, B, frames)
    qf = q.reshape(-1)
    U = 0.5 * float(k @ qf**2) - mB
    grad = k * qf - tau
    ne = len(qf)
    if gravity is None:
        a, b = _generators(axes, M, B)
    else:
        N, tau_g, nw = _gravity_terms(q, gravity, frames)
        U -= nw
        grad = grad - tau_g
        a, b = _generators(axes, M, B, N, np.asarray(gravity[1], dtype=float))
    H = a @ b.T  # -d tau_e / d q_f, valid for f <= e
    H.flat[::ne + 1] += k
    if symmetric:
        H = np.where(_lower_mask(ne), H, H.T)
    return U, grad, H


def equilibrium_sensitivities(q, k, m_body, B, lengths, gravity=None):
    """Analytic pieces for the implicit-function derivative of an equilibrium.

    Returns (H, dg_dm, dg_dB, dP_dq) for the chain gradient g = dU/dq:
    H (3n, 3n) the energy Hessian; dg_dm (3n, 3n) the derivative of g w.r.t. the body
    moments (row-major per segment); dg_dB (3n, 3) w.r.t. the base-frame field;
    dP_dq (n+1, 3, 3n) of every chain point w.r.t. the joint angles. At an equilibrium
    q*(theta) with g = 0, dq*/dtheta = -H^-1 dg/dtheta. ``gravity`` (see
    :func:`energy_derivatives`) enters H only: the load depends on neither m nor B.
    """
    q = np.asarray(q, dtype=float).reshape(-1, 3)
    n = len(q)
    B = np.asarray(B, dtype=float)
    _, _, H = energy_derivatives(q, k, m_body, B, gravity=gravity)
    axes, rots = elementary_frames(q)
    m_world = np.einsum("nij,nj->ni", rots, np.asarray(m_body, dtype=float).reshape(-1, 3))
    distal = np.cumsum(m_world[::-1], axis=0)[::-1]
    M = np.repeat(distal, 3, axis=0)
    seg_of = np.repeat(np.arange(n), 3)
    # tau_e = sum_{i >= seg(e)} (R_i m_i) . (B x w_e): d tau_e / d m_i = R_i^T (B x w_e)
    bw = _cross(B, axes)  # (3n, 3)
    dtau_dm = np.einsum("iab,ea->eib", rots, bw)  # (3n, n, 3)
    dtau_dm *= (np.arange(n)[None, :] >= seg_of[:, None])[:, :, None]
    dg_dm = -dtau_dm.reshape(3 * n, 3 * n)
    # tau_e = B . (w_e x M_e)
    dg_dB = -_cross(axes, M)
    lengths = np.broadcast_to(np.asarray(lengths, dtype=float), (n,))
    pts = np.vstack([np.zeros(3), np.cumsum(rots[:, :, 2] * lengths[:, None], axis=0)])
    # d p_j / d q_e = w_e x (p_j - o_e) for joints proximal to point j (o_e = joint origin)
    rel = pts[:, None, :] - pts[seg_of][None, :, :]  # (n+1, 3n, 3)
    dP = _cross(axes[None, :, :], rel)
    dP *= (np.arange(n + 1)[:, None] > seg_of[None, :])[:, :, None]
    return H, dg_dm, dg_dB, np.transpose(dP, (0, 2, 1))
