"""LAPACK's Cholesky (dpotrf, dpotrs) and smallest eigenvalue (dsyevr) for the replay,
without importing scipy.linalg.

The replay factors a few hundred small symmetric matrices per schedule; what it needs is
the factorisation that also tells whether the matrix is positive definite (dpotrf's
``info``) and the triangular solves with it (dpotrs). numpy has the first but not the
second, and solving through ``numpy.linalg.solve`` costs an LU factorisation more per
Newton step; and for the one eigenvalue a frame reports, dsyevr with a one-index range
costs half of numpy's all-eigenvalue ``eigvalsh``. ``scipy.linalg.lapack`` has them all, but importing the ``scipy.linalg``
package costs about 0.2 s (through scipy's array-API layer, which imports numpy.f2py,
numpy.testing and more): more than the whole replay, for a command whose process should
take a quarter of a second. So the compiled LAPACK wrapper that ``scipy.linalg.lapack``
itself re-exports, ``scipy.linalg._flapack``, is loaded on its own (about 4 ms). Should
that ever fail (a scipy that moved or renamed it), the public ``scipy.linalg.lapack`` is
imported instead: slower to start, same numbers.

Matrices are passed as the transpose of a C-ordered array whose *lower* triangle holds
the matrix (a Fortran-ordered view with the matrix in its upper triangle): no copy to
Fortran order, and the other triangle is never read.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import os

import numpy as np


def _load_flapack():
    try:
        spec = importlib.util.find_spec("scipy")
        folder = os.path.join(os.path.dirname(spec.origin), "linalg")
        for suffix in importlib.machinery.EXTENSION_SUFFIXES:
            path = os.path.join(folder, "_flapack" + suffix)
            if os.path.exists(path):
                loader = importlib.machinery.ExtensionFileLoader("scipy.linalg._flapack", path)
                module = importlib.util.module_from_spec(
                    importlib.util.spec_from_file_location("scipy.linalg._flapack", path, loader=loader))
                loader.exec_module(module)
                return module.dpotrf, module.dpotrs, module.dsyevr
    except Exception:  # noqa: BLE001 - any failure of the shortcut: use the public module
        pass
    from scipy.linalg import lapack

    return lapack.dpotrf, lapack.dpotrs, lapack.dsyevr


_dpotrf, _dpotrs, _dsyevr = _load_flapack()


def cholesky_lower(H_lower: np.ndarray):
    """The Cholesky factor of the symmetric matrix in the lower triangle of ``H_lower``,
    or None where it is not positive definite (or not finite)."""
    factor, info = _dpotrf(H_lower.T, lower=0, clean=0)
    if info != 0 or not np.isfinite(factor[-1, -1]):
        return None
    return factor


def cholesky_solve(factor: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with H x = b, for ``factor = cholesky_lower(H)``."""
    x, info = _dpotrs(factor, b, lower=0)
    if info != 0:  # only for malformed arguments, never for a valid factor
        raise ValueError(f"dpotrs: argument {-info} is invalid")
    return x


def min_eigenvalue(H_lower: np.ndarray) -> float:
    """The smallest eigenvalue of the symmetric matrix in the lower triangle of ``H_lower``."""
    w, _, _, _, info = _dsyevr(H_lower.T, compute_v=0, range="I", il=1, iu=1, lower=0)
    if info != 0:
        raise np.linalg.LinAlgError(f"dsyevr failed (info {info})")
    return float(w[0])
