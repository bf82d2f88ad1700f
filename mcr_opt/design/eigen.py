"""The derivative of a Hessian eigenvalue along the chain, as one CasADi Function."""

from __future__ import annotations

from functools import lru_cache

import casadi as ca

from .. import model_symbolic


@lru_cache(maxsize=None)
def eigen_directional(n: int, gravity: bool = False) -> ca.Function:
    """c = v^T H v and its gradients w.r.t. (q, m, B) for an n-segment chain.

    With v a unit eigenvector of the energy Hessian H, c is its eigenvalue and the
    gradients are the eigenvalue's (for a simple eigenvalue): dc = v^T dH v. The
    second directional derivative of U along v costs O(n) (forward over reverse), not the
    O(n^2) of H itself. Shorter chains are evaluated padded (q = m = v = 0 past their
    end, k = 1), so one Function serves every row of an insertion. ``gravity``: two more
    inputs, the gravity term's n (3n, zero past the end) and w (mcr_opt.model); the load
    depends on no design variable, so it enters c and the q-gradient only.
    """
    q = ca.SX.sym("q", 3 * n)
    m = ca.SX.sym("m", 3 * n)
    k = ca.SX.sym("k", 3 * n)
    B = ca.SX.sym("B", 3)
    v = ca.SX.sym("v", 3 * n)
    grav = (ca.SX.sym("n", 3 * n), ca.SX.sym("w", 3)) if gravity else None
    U, _ = model_symbolic.symbolic_chain(q, m, k, B, [1.0] * n, grav)
    c = ca.dot(v, ca.jtimes(ca.gradient(U, q), q, v))
    extra, names = (list(grav), ["n", "w"]) if gravity else ([], [])
    return ca.Function("eigen_directional", [q, m, k, B, v, *extra],
                       [c, ca.gradient(c, q), ca.gradient(c, m), ca.gradient(c, B)],
                       ["q", "m", "k", "B", "v", *names], ["c", "dc_dq", "dc_dm", "dc_dB"])
