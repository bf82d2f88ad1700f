"""``M x + c`` for numeric or CasADi ``x``: the profiles and field parametrizations are
affine maps that the NLPs apply to symbols and the replay-based model to numbers."""

from __future__ import annotations

import numpy as np


def affine(M: np.ndarray, x, c: np.ndarray | None = None):
    """M @ x (+ c), symbolic when x is a CasADi SX/MX, numpy otherwise."""
    if hasattr(x, "sparsity"):  # a CasADi symbol or expression
        import casadi as ca

        y = ca.mtimes(ca.DM(M), x)
        return y if c is None else y + ca.DM(c)
    y = M @ np.asarray(x, dtype=float)
    return y if c is None else y + c
