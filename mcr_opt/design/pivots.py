"""A row's stability as a smooth function of the design: the soft minimum of its LDL^T pivots.

The energy Hessian H of a row's equilibrium is positive definite exactly when every pivot
D_e of its LDL^T factorisation (joints eliminated from the base, the O(n) recursion of
:func:`mcr_opt.model.ldl_pivots`) is positive, and each pivot bounds the smallest
eigenvalue from above (D_e >= lambda_min(H), by interlacing: D_e = 1 / (H_1..e^-1)_ee).
The design constrains the soft minimum

    s = -tau log sum_e exp(-D_e / tau)      (<= min_e D_e, at most tau ln(n) below it)

which is smooth everywhere, also where two pivots cross (the smallest eigenvalue is not
smooth where two eigenvalues cross, and at a constrained optimum they usually do). The
pivots of H itself (not of H - mu I) are used: at a stable equilibrium, the only kind the
replay's continuation returns, every leading minor is positive, so the recursion never
divides by zero, whereas the pivots of H - mu I have poles wherever a leading block's
smallest eigenvalue crosses mu (docs/design.md, "Stability").
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca

from .. import model_symbolic


@lru_cache(maxsize=None)
def pivot_softmin(n: int, gravity: bool = False) -> ca.Function:
    """(q, m, k, B, tau[, n, w]) -> (s, ds/dq, ds/dm, ds/dB) for an n-segment chain.

    s is the soft minimum (temperature tau, the units of k) of the Hessian's LDL^T pivots.
    Shorter chains are evaluated padded past their end with q = m = 0 and a large k (the
    padded joints' pivots are then their k and drop out of the soft minimum), so one
    Function serves every row. ``gravity``: the load terms n (3n) and w (3), as
    :func:`mcr_opt.model_symbolic.chain_functions`.
    """
    q, m, k, B, _ = model_symbolic.pivot_args(n)
    tau = ca.SX.sym("tau")
    grav = model_symbolic.gravity_args(n) if gravity else None
    a, b = model_symbolic.symbolic_generators(q, m, B, grav)
    D = model_symbolic.symbolic_pivots(a, b, k, 0.0)
    low = ca.mmin(D)  # the shift keeps exp() in range; s and its gradient do not depend on it
    s = low - tau * ca.log(ca.sum1(ca.exp(-(D - low) / tau)))
    extra, names = (list(grav), ["n", "w"]) if gravity else ([], [])
    return ca.Function("pivot_softmin", [q, m, k, B, tau, *extra],
                       [s, ca.gradient(s, q), ca.gradient(s, m), ca.gradient(s, B)],
                       ["q", "m", "k", "B", "tau", *names], ["s", "ds_dq", "ds_dm", "ds_dB"])
