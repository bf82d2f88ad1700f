"""The chain model of docs/conventions.md as CasADi expressions and Functions (for the NLPs).

The same chain as :mod:`mcr_opt.model` (same frames, signs and flattening: see there),
built symbolically so that CasADi's automatic differentiation gives the NLPs their
gradients and Hessians. It lives apart from the numpy model because importing CasADi
costs more than a whole replay, and the replay, the rig and the planner need only numpy.
The tests check the two against each other and against finite differences.

Gravity (``gravity=True`` builders, ``gravity = (n, w)`` expressions): the second field of
:mod:`mcr_opt.model`, energy ``- sum_i (R_i n_i) . w``, generators of rank 5.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca


def _ca_rot(axis: int, angle):
    c, s = ca.cos(angle), ca.sin(angle)
    if axis == 0:
        return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))
    if axis == 1:
        return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


def symbolic_chain(q, m_body, k, B, lengths, gravity=None):
    """CasADi expressions (U, points) for symbolic joint angles q (3n vector).

    ``m_body`` and ``k`` are 3n vectors (row-major per link), ``lengths`` n values.
    ``points`` is a 3 x (n+1) matrix: origin, then each link end. ``gravity``: (n_body
    (3n), w (3)) adds the load's potential - sum_i (R_i n_i) . w (mcr_opt.model).
    """
    n = q.shape[0] // 3
    r = ca.SX.eye(3) if isinstance(q, ca.SX) else ca.DM.eye(3)
    p = ca.DM.zeros(3, 1)
    pts = [p]
    U = 0.5 * ca.dot(k, q**2)
    for i in range(n):
        r = r @ _ca_rot(0, q[3 * i]) @ _ca_rot(1, q[3 * i + 1]) @ _ca_rot(2, q[3 * i + 2])
        U = U - ca.dot(r @ m_body[3 * i:3 * i + 3], B)
        if gravity is not None:
            U = U - ca.dot(r @ gravity[0][3 * i:3 * i + 3], gravity[1])
        p = p + r[:, 2] * lengths[i]
        pts.append(p)
    return U, ca.horzcat(*pts)


@lru_cache(maxsize=None)
def chain_functions(n: int, gravity: bool = False) -> dict[str, ca.Function]:
    """Named CasADi Functions for an n-link chain, built once per size.

    energy(q, m, k, B) -> U; gradient -> dU/dq; hessian -> d2U/dq2;
    residual -> lambda = -dU/dq (paper Eq. 2); points(q, l) -> 3 x (n+1).
    q, m, k are 3n vectors (row-major per link); B is the base-frame field [T].
    ``gravity``: the first four take two more inputs, n (3n) and w (3), the gravity term.
    """
    q = ca.SX.sym("q", 3 * n)
    m = ca.SX.sym("m", 3 * n)
    k = ca.SX.sym("k", 3 * n)
    B = ca.SX.sym("B", 3)
    lengths = ca.SX.sym("l", n)
    grav = (ca.SX.sym("n", 3 * n), ca.SX.sym("w", 3)) if gravity else None
    U, pts = symbolic_chain(q, m, k, B, lengths, grav)
    g = ca.gradient(U, q)
    H = ca.hessian(U, q)[0]
    args, names = [q, m, k, B], ["q", "m", "k", "B"]
    if gravity:
        args, names = args + list(grav), names + ["n", "w"]
    return {
        "energy": ca.Function("energy", args, [U], names, ["U"]),
        "gradient": ca.Function("gradient", args, [g], names, ["dU_dq"]),
        "residual": ca.Function("residual", args, [-g], names, ["lambda"]),
        "hessian": ca.Function("hessian", args, [H], names, ["H"], {"cse": True}),
        "points": ca.Function("points", [q, lengths], [pts], ["q", "l"], ["points"]),
    }


def symbolic_generators(q, m_body, B, gravity=None):
    """CasADi (a, b), each 3n x 4: the Hessian's magnetic part, -d tau_e/d q_f = a_e . b_f
    for f <= e, as :func:`mcr_opt.model.hessian_generators` (same formula, same signs);
    with ``gravity`` = (n_body, w), 3n x 5."""
    n = q.shape[0] // 3
    r = ca.SX.eye(3)
    axes, m_world, n_world = [], [], []
    for i in range(n):
        rx = r @ _ca_rot(0, q[3 * i])
        rxy = rx @ _ca_rot(1, q[3 * i + 1])
        axes += [r[:, 0], rx[:, 1], rxy[:, 2]]  # each elementary axis before it turns
        r = rxy @ _ca_rot(2, q[3 * i + 2])
        m_world.append(r @ m_body[3 * i:3 * i + 3])
        if gravity is not None:
            n_world.append(r @ gravity[0][3 * i:3 * i + 3])
    distal = _distal_sums(m_world)
    distal_n = _distal_sums(n_world) if gravity is not None else None
    a_rows, b_rows = [], []
    for e, w in enumerate(axes):
        M = distal[e // 3]
        wb, wm = ca.dot(w, B), ca.dot(w, M)
        a3 = wm * B + ca.dot(M, B) * w - M * wb
        if gravity is None:
            a_rows.append(ca.vertcat(a3, -wm).T)
            b_rows.append(ca.vertcat(w, wb).T)
            continue
        N, W = distal_n[e // 3], gravity[1]
        ww, wn = ca.dot(w, W), ca.dot(w, N)
        a3 = a3 + wn * W + ca.dot(N, W) * w - N * ww
        a_rows.append(ca.vertcat(a3, -wm, -wn).T)
        b_rows.append(ca.vertcat(w, wb, ww).T)
    return ca.vertcat(*a_rows), ca.vertcat(*b_rows)


def _distal_sums(vectors):
    """Per link, the sum of the vectors of it and every link distal to it."""
    out = [None] * len(vectors)
    acc = ca.SX.zeros(3, 1)
    for i in reversed(range(len(vectors))):
        acc = acc + vectors[i]
        out[i] = acc
    return out


def symbolic_pivots(a, b, k, mu):
    """The LDL^T pivots of H - mu I as CasADi expressions: the O(n) recursion of
    :func:`mcr_opt.model.ldl_pivots` (a 4x4 state carried from the base).

    The recursion divides by each pivot, so its later pivots have poles where an earlier
    one crosses zero: as NLP constraints use :func:`lifted_pivot_residuals` instead.
    """
    P = ca.SX.zeros(a.shape[1], a.shape[1])
    D = []
    for e in range(a.shape[0]):
        ae, be = a[e, :].T, b[e, :].T
        Pa = P @ ae
        d = k[e] - mu + ca.dot(ae, be) - ca.dot(ae, Pa)
        r = be - Pa
        P = P + (r @ r.T) / d
        D.append(d)
    return ca.vertcat(*D)


@lru_cache(maxsize=None)
def pivot_function(n: int, gravity: bool = False) -> ca.Function:
    """pivots(q, m, k, B, mu) -> the n*3 LDL^T pivots of the energy Hessian minus mu I
    (``gravity``: two more inputs n, w, as :func:`chain_functions`)."""
    q, m, k, B, mu = pivot_args(n)
    grav = gravity_args(n) if gravity else None
    a, b = symbolic_generators(q, m, B, grav)
    extra, names = (list(grav), ["n", "w"]) if gravity else ([], [])
    return ca.Function("pivots", [q, m, k, B, mu, *extra], [symbolic_pivots(a, b, k, mu)],
                       ["q", "m", "k", "B", "mu", *names], ["D"])


@lru_cache(maxsize=None)
def lifted_pivot_function(n: int, gravity: bool = False) -> ca.Function:
    """lifted_pivots(q, m, k, B, mu, d, c, P) -> the residuals of
    :func:`lifted_pivot_residuals` for an n-link chain (3n joints): d (3n) the pivots,
    c (12n) the multipliers (4 per joint), P (10 (3n - 1)) the packed symmetric 4x4
    states after every joint but the last. ``gravity``: inputs (..., P, n, w) and rank 5:
    c (15n), P (15 (3n - 1)) (:func:`lifted_sizes`)."""
    q, m, k, B, mu = pivot_args(n)
    ne = 3 * n
    r = 5 if gravity else 4
    _, n_c, n_P = lifted_sizes(n, r)
    d, c, P = ca.SX.sym("d", ne), ca.SX.sym("c", n_c), ca.SX.sym("P", n_P)
    grav = gravity_args(n) if gravity else None
    a, b = symbolic_generators(q, m, B, grav)
    extra, names = (list(grav), ["n", "w"]) if gravity else ([], [])
    return ca.Function("lifted_pivots", [q, m, k, B, mu, d, c, P, *extra],
                       [lifted_pivot_residuals(a, b, k, mu, d, ca.reshape(c, r, ne).T, P)],
                       ["q", "m", "k", "B", "mu", "d", "c", "P", *names], ["residuals"])


def lifted_sizes(n: int, rank: int = 4) -> tuple[int, int, int]:
    """(d, c, P) sizes of the lifted recursion of an n-link chain at generator rank r:
    3n pivots, r 3n multipliers, r (r + 1) / 2 (3n - 1) packed states."""
    ne = 3 * n
    return ne, rank * ne, rank * (rank + 1) // 2 * (ne - 1)


def packed_indices(rank: int = 4) -> list[tuple[int, int]]:
    """The upper triangle of a symmetric r x r matrix, row by row (how it is packed)."""
    return [(i, j) for i in range(rank) for j in range(i, rank)]


PACKED = packed_indices(4)  # a symmetric 4x4, packed as 10


def unpack_symmetric(v, rank: int = 4):
    """A symmetric r x r CasADi matrix (4x4 by default) from its packed entries
    (:func:`packed_indices`)."""
    M = ca.SX.zeros(rank, rank)
    for s, (i, j) in enumerate(packed_indices(rank)):
        M[i, j] = v[s]
        M[j, i] = v[s]
    return M


def lifted_pivot_residuals(a, b, k, mu, d, c, P_packed):
    """The pivot recursion with every quantity it carries as an unknown.

    Written as explicit functions of the design, the later pivots have poles where an
    earlier one crosses zero, and their derivatives grow like 1/D near an active
    stability constraint: an ill-conditioned single shooting of the recursion. Lifted
    like a multiple shooting, joint e contributes the local polynomial residuals
    d_e - (k_e - mu + a_e . b_e - a_e^T P_e a_e), d_e c_e - (b_e - P_e a_e) and
    P_(e+1) - (P_e + d_e c_e c_e^T), P_0 = 0: no division, 15 unknowns per joint (21 at
    rank 5, with gravity; O(n); a Cholesky factor has O(n^2)), banded Jacobians. Where
    they vanish, d are the exact pivots of H - mu I, so d >= 0 (a bound) is
    lambda_min(H) >= mu.
    """
    ne, r = a.shape
    packed = packed_indices(r)
    size = len(packed)
    P = ca.SX.zeros(r, r)
    out = []
    for e in range(ne):
        ae, be, ce = a[e, :].T, b[e, :].T, c[e, :].T
        Pa = P @ ae
        out.append(d[e] - (k[e] - mu + ca.dot(ae, be) - ca.dot(ae, Pa)))
        out.append(d[e] * ce - (be - Pa))
        if e < ne - 1:
            nxt = unpack_symmetric(P_packed[size * e:size * e + size], r)
            update = P + d[e] * (ce @ ce.T)
            out.append(ca.vertcat(*[nxt[i, j] - update[i, j] for i, j in packed]))
            P = nxt
    return ca.vertcat(*out)


def gravity_args(n: int):
    """The gravity inputs (n (3n), w (3)) as CasADi symbols."""
    return ca.SX.sym("n", 3 * n), ca.SX.sym("w", 3)


def pivot_args(n: int):
    """The chain inputs (q, m, k (3n each), B (3), mu) as CasADi symbols."""
    return (ca.SX.sym("q", 3 * n), ca.SX.sym("m", 3 * n), ca.SX.sym("k", 3 * n), ca.SX.sym("B", 3),
            ca.SX.sym("mu"))
