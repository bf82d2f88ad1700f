"""The chain model of docs/conventions.md as CasADi expressions and Functions (for the NLPs).

The same chain as :mod:`mcr_opt.model` (same frames, signs and flattening: see there),
built symbolically so that CasADi's automatic differentiation gives the NLPs their
gradients and Hessians. It lives apart from the numpy model because importing CasADi
costs more than a whole replay, and the replay, the rig and the planner need only numpy.
The tests check the two against each other and against finite differences.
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


def symbolic_chain(q, m_body, k, B, lengths):
    """CasADi expressions (U, points) for symbolic joint angles q (3n vector).

    ``m_body`` and ``k`` are 3n vectors (row-major per link), ``lengths`` n values.
    ``points`` is a 3 x (n+1) matrix: origin, then each link end.
    """
    n = q.shape[0] // 3
    r = ca.SX.eye(3) if isinstance(q, ca.SX) else ca.DM.eye(3)
    p = ca.DM.zeros(3, 1)
    pts = [p]
    U = 0.5 * ca.dot(k, q**2)
    for i in range(n):
        r = r @ _ca_rot(0, q[3 * i]) @ _ca_rot(1, q[3 * i + 1]) @ _ca_rot(2, q[3 * i + 2])
        U = U - ca.dot(r @ m_body[3 * i:3 * i + 3], B)
        p = p + r[:, 2] * lengths[i]
        pts.append(p)
    return U, ca.horzcat(*pts)


@lru_cache(maxsize=None)
def chain_functions(n: int) -> dict[str, ca.Function]:
    """Named CasADi Functions for an n-link chain, built once per size.

    energy(q, m, k, B) -> U; gradient -> dU/dq; hessian -> d2U/dq2;
    residual -> lambda = -dU/dq (paper Eq. 2); points(q, l) -> 3 x (n+1).
    q, m, k are 3n vectors (row-major per link); B is the base-frame field [T].
    """
    q = ca.SX.sym("q", 3 * n)
    m = ca.SX.sym("m", 3 * n)
    k = ca.SX.sym("k", 3 * n)
    B = ca.SX.sym("B", 3)
    lengths = ca.SX.sym("l", n)
    U, pts = symbolic_chain(q, m, k, B, lengths)
    g = ca.gradient(U, q)
    H = ca.hessian(U, q)[0]
    args, names = [q, m, k, B], ["q", "m", "k", "B"]
    return {
        "energy": ca.Function("energy", args, [U], names, ["U"]),
        "gradient": ca.Function("gradient", args, [g], names, ["dU_dq"]),
        "residual": ca.Function("residual", args, [-g], names, ["lambda"]),
        "hessian": ca.Function("hessian", args, [H], names, ["H"], {"cse": True}),
        "points": ca.Function("points", [q, lengths], [pts], ["q", "l"], ["points"]),
    }
