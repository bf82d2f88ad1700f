"""A row's stability as a smooth function of the design: the spectral soft minimum.

For a row's energy Hessian H (eigenvalues lambda_i, unit eigenvectors v_i) the design
constrains

    s = -tau log sum_i exp(-lambda_i / tau)      (<= lambda_min, at most tau ln(n) below it)

It is a smooth function of the matrix, also where two eigenvalues cross (where the
smallest eigenvalue alone has a kink): ds = tr(W dH), W = sum_i w_i v_i v_i^T with the
soft-min weights w_i, so ds = sum_i w_i v_i^T dH v_i, each term the O(n) second
directional derivative of :func:`.eigen.eigen_directional`. Because s never exceeds the
smallest eigenvalue, ``s >= margin`` keeps every eigenvalue above the margin: a bound on
how close the row is to a fold, where the branch the robot follows ends and it snaps.

Why not the LDL^T pivots of H: every pivot bounds lambda_min from above, but only loosely
(D_e = 1 / (H^-1)_ee, about lambda_min / v_1e^2 near a fold), so a bound on them is no
margin. Measured on the bile duct (docs/design.md, "Stability"): a design with every
pivot soft minimum above 7.6 had a row at lambda_min = 0.56 (margin 1.0), and a fold 0.002
away in the design variables, where the replay snapped to a branch 4000 mm^2 worse.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from .eigen import eigen_directional

# Eigenpairs weighed less than this in the soft minimum are left out of it and of its
# gradient: at the margin's temperature a handful of the lowest eigenpairs carry it.
WEIGHT_FLOOR = 1e-6
FIRST_PAIRS = 6  # eigenpairs computed at first; doubled until the last one weighs below the floor


def spectral_soft_min(H, tau: float):
    """(s, weights, vectors (ne, p)) of the soft minimum of a Hessian's eigenvalues at
    temperature tau [the units of H]: only the lowest eigenpairs that weigh more than
    :data:`WEIGHT_FLOOR` (those below weigh less than e^-14 each)."""
    A = H.dense_lower()
    A = np.tril(A) + np.tril(A, -1).T
    n = len(A)
    p = min(FIRST_PAIRS, n)
    while True:
        w, V = scipy.linalg.eigh(A, subset_by_index=(0, p - 1), driver="evr")
        low = float(w[0])
        e = np.exp(-(w - low) / tau)
        if p == n or e[-1] / np.sum(e) < WEIGHT_FLOOR:
            break
        p = min(2 * p, n)
    total = float(np.sum(e))
    weights = e / total
    keep = weights >= WEIGHT_FLOOR
    keep[0] = True
    return low - tau * np.log(total), weights[keep], V[:, keep]


def stability_gradients(n: int, gravity: bool, rows, spectra, gravity_extra) -> list:
    """Per row, (ds/dq, ds/dm, ds/dB) of its spectral soft minimum [units of H]:
    ds = sum_i w_i v_i^T dH v_i over the eigenpairs it weighs, as one mapped call of
    :func:`.eigen.eigen_directional` over every (row, eigenvector) pair, each padded to the
    whole n-segment robot. ``rows``: (links, k, m, B_base, q) per row; ``spectra``: the
    rows' :func:`spectral_soft_min`; ``gravity_extra(r)``: () or ((n_body, w),)."""
    pairs = [(j, w, v) for j, (_, weights, V) in enumerate(spectra) for w, v in zip(weights, V.T)]
    P = len(pairs)
    Q, M, Vs = np.zeros((3 * n, P)), np.zeros((3 * n, P)), np.zeros((3 * n, P))
    K, B, N, W = np.ones((3 * n, P)), np.zeros((3, P)), np.zeros((3 * n, P)), np.zeros((3, P))
    for c, (j, _, v) in enumerate(pairs):
        _, k, m, B_base, q = rows[j]
        e = q.size
        Q[:e, c], M[:e, c], K[:e, c], B[:, c], Vs[:e, c] = q.reshape(-1), m.reshape(-1), k.reshape(-1), B_base, v
        for n_body, w in gravity_extra(len(q)):
            N[:e, c], W[:, c] = np.asarray(n_body).reshape(-1), w
    extra = (N, W) if gravity else ()
    _, dc_dq, dc_dm, dc_dB = (np.array(o) for o in eigen_directional(n, gravity).map(P)(Q, M, K, B, Vs, *extra))
    out = [[np.zeros(q.size), np.zeros(q.size), np.zeros(3)] for (*_, q) in rows]
    for c, (j, w, _) in enumerate(pairs):
        e = rows[j][4].size
        out[j][0] += w * dc_dq[:e, c]
        out[j][1] += w * dc_dm[:e, c]
        out[j][2] += w * dc_dB[:, c]
    return [tuple(o) for o in out]
