"""A row's stability as a smooth function of the design: its softness, a spectral penalty.

For a row's energy Hessian H (eigenvalues lambda_i, unit eigenvectors v_i), a margin mu
and a band top lambda_c > mu, the design constrains

    c = sum_i psi(lambda_i) <= 1,   psi(lambda) = ((lambda_c - lambda)_+ / (lambda_c - mu))^3

Each psi(lambda_i) <= c, so c <= 1 keeps every eigenvalue at or above the margin: a bound
on how close the row is to a fold, where the branch the robot follows ends and it snaps.
psi is twice continuously differentiable, and so is c as a function of the matrix (a
spectral function of a C^2 psi), also where two eigenvalues cross, where the smallest
eigenvalue alone has a kink: dc = sum_i psi'(lambda_i) v_i^T dH v_i, each term the O(n)
second directional derivative of :func:`.eigen.eigen_directional`. Only the eigenvalues
below lambda_c count, so a row far from any fold costs nothing (c = 0), and a row near
one needs its few lowest eigenpairs only.

Why not the LDL^T pivots of H: every pivot bounds lambda_min from above, but only loosely
(D_e = 1 / (H^-1)_ee, about lambda_min / v_1e^2 near a fold), so a bound on them is no
margin. Measured on the bile duct (docs/design.md, "Constraints"): a design with every
pivot soft minimum above 7.6 had a row at lambda_min = 0.56 (margin 1.0), and a fold 0.002
away in the design variables, where the replay snapped to a branch 4000 mm^2 worse. Why
not a soft minimum over all eigenvalues: at zero field a segmented chain's bending
eigenvalues are all equal, so in the weak-field rows a hundred eigenpairs carry it (1.3 s
per Jacobian on the bile duct, against 0.03 s for the penalty).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from .eigen import eigen_directional

# a row whose replayed smallest eigenvalue is this much above the band top is skipped (the
# replay certifies its eigenvalue to a relative tolerance far below this)
SKIP_GUARD = 1.01


def softness(H, margin: float, band_top: float, lowest: float | None = None):
    """(c, weights dc/dlambda_i, vectors (ne, p)) of a Hessian (:mod:`mcr_opt.replay`'s
    ``dense_lower`` interface) for a margin and band top in its units. ``lowest``: its
    smallest eigenvalue where already known (a row whose lowest is above the band is
    skipped without a decomposition)."""
    if lowest is not None and lowest > SKIP_GUARD * band_top:
        return 0.0, np.zeros(0), np.zeros((H.ne, 0))
    # LAPACK reads the lower triangle only, which is what dense_lower holds
    w, V = scipy.linalg.eigh(H.dense_lower(), lower=True, subset_by_value=(-np.inf, band_top), driver="evr")
    if w.size == 0:
        return 0.0, np.zeros(0), np.zeros((H.ne, 0))
    x = (band_top - w) / (band_top - margin)
    return float(np.sum(x ** 3)), -3.0 * x ** 2 / (band_top - margin), V


def spectral_gradients(n: int, gravity: bool, rows, spectra, gravity_extra) -> list:
    """Per row, (dc/dq, dc/dm, dc/dB) of a spectral function c = sum_i f(lambda_i) of its
    Hessian: dc = sum_i f'(lambda_i) v_i^T dH v_i, as one mapped call of
    :func:`.eigen.eigen_directional` over every (row, eigenvector) pair, each padded to the
    whole n-segment robot. ``rows``: (links, k, m, B_base, q) per row; ``spectra``: per row
    (c, f'(lambda_i), v_i) (:func:`softness`); ``gravity_extra(r)``: () or ((n_body, w),)."""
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
    out = [[np.zeros(q.size), np.zeros(q.size), np.zeros(3)] for (*_, q) in rows]
    if P == 0:
        return [tuple(o) for o in out]
    extra = (N, W) if gravity else ()
    _, dc_dq, dc_dm, dc_dB = (np.array(o) for o in eigen_directional(n, gravity).map(P)(Q, M, K, B, Vs, *extra))
    for c, (j, w, _) in enumerate(pairs):
        e = rows[j][4].size
        out[j][0] += w * dc_dq[:e, c]
        out[j][1] += w * dc_dm[:e, c]
        out[j][2] += w * dc_dB[:, c]
    return [tuple(o) for o in out]
