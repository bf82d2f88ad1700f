"""The replay's dense path: LAPACK's Cholesky (dpotrf, dpotrs) and smallest eigenvalue
(dsyevr), without importing scipy.linalg, and :class:`DenseChain`, the chain's energy
and dense Hessian from :mod:`mcr_opt.model`. The replay takes this path only where the
compiled kernel of the structured O(n) path cannot be had (docs/replay.md); the same
equilibria either way, O(n^3) per Newton step instead of O(n).

The replay factors a few hundred small symmetric matrices per schedule; what it needs is
the factorisation that also tells whether the matrix is positive definite (dpotrf's
``info``) and the triangular solves with it (dpotrs). numpy has the first but not the
second, and solving through ``numpy.linalg.solve`` costs an LU factorisation more per
Newton step; and for the one eigenvalue a frame reports, dsyevr with a one-index range
costs half of numpy's all-eigenvalue ``eigvalsh``. ``scipy.linalg.lapack`` has them all, but importing the ``scipy.linalg``
package costs about 0.2 s (through scipy's array-API layer, which imports numpy.f2py,
numpy.testing and more): more than the whole replay, for a command whose process should
take a quarter of a second. So the compiled LAPACK wrapper that ``scipy.linalg.lapack``
itself re-exports, ``scipy.linalg._flapack``, is loaded on its own (about 4 ms, on first
use: the structured path never needs it). Should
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

from .. import model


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


_ROUTINES = []  # (dpotrf, dpotrs, dsyevr), loaded on first use


def _lapack():
    if not _ROUTINES:
        _ROUTINES.extend(_load_flapack())
    return _ROUTINES


def cholesky_lower(H_lower: np.ndarray):
    """The Cholesky factor of the symmetric matrix in the lower triangle of ``H_lower``,
    or None where it is not positive definite (or not finite)."""
    factor, info = _lapack()[0](H_lower.T, lower=0, clean=0)
    if info != 0 or not np.isfinite(factor[-1, -1]):
        return None
    return factor


def cholesky_solve(factor: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with H x = b, for ``factor = cholesky_lower(H)``."""
    x, info = _lapack()[1](factor, b, lower=0)
    if info != 0:  # only for malformed arguments, never for a valid factor
        raise ValueError(f"dpotrs: argument {-info} is invalid")
    return x


def min_eigenvalue(H_lower: np.ndarray) -> float:
    """The smallest eigenvalue of the symmetric matrix in the lower triangle of ``H_lower``."""
    w, _, _, _, info = _lapack()[2](H_lower.T, compute_v=0, range="I", il=1, iu=1, lower=0)
    if info != 0:
        raise np.linalg.LinAlgError(f"dsyevr failed (info {info})")
    return float(w[0])


class DenseHessian:
    """One Hessian as a dense matrix (its lower triangle) and its Cholesky factor: the
    replay's path where the compiled kernel is not available (docs/replay.md)."""

    __slots__ = ("H_lower", "factor", "ne")

    def __init__(self, H_lower: np.ndarray):
        self.H_lower, self.ne = H_lower, len(H_lower)
        self.factor = cholesky_lower(H_lower) if self.ne else np.zeros((0, 0))

    @property
    def positive_definite(self) -> bool:
        return self.factor is not None

    def solve(self, g: np.ndarray) -> np.ndarray:
        return cholesky_solve(self.factor, g)

    @property
    def pivots(self) -> np.ndarray:
        """The LDL^T pivots (base first): the squared diagonal of the Cholesky factor, or,
        where H is not positive definite, the unpivoted elimination's."""
        if self.factor is not None:
            return np.diag(self.factor) ** 2
        H = self.H_lower + np.tril(self.H_lower, -1).T
        D = np.empty(self.ne)
        for e in range(self.ne):
            D[e] = H[e, e]
            if D[e] != 0.0:
                H[e + 1:, e + 1:] -= np.outer(H[e + 1:, e], H[e, e + 1:]) / D[e]
        return D

    def min_eigenvalue(self) -> float:
        return min_eigenvalue(self.H_lower)

    def min_eigenpair(self, start=None):
        """(smallest eigenvalue, None, 1): the structured Hessian's interface; dsyevr needs
        no start vector and returns no eigenvector here."""
        return min_eigenvalue(self.H_lower), None, 1

    def dense_lower(self) -> np.ndarray:
        return self.H_lower


class _FrameCache:
    """The geometry (``model.elementary_frames``) of the last pose evaluated.

    The replay evaluates the same pose twice in two common cases: the previous
    equilibrium at the next field sub-step, and a line search's accepted point when the
    Newton iteration continues from it. The frames depend on the joint angles only, so
    they are reused: the same numbers, one computation.
    """

    def __init__(self):
        self._q = None
        self._frames = None

    def __call__(self, q: np.ndarray):
        if self._q is None or self._q.shape != q.shape or not np.array_equal(self._q, q):
            self._frames = model.elementary_frames(q)
            self._q = q.copy()
        return self._frames


class DenseChain:
    """The chain's energy and derivatives from :mod:`mcr_opt.model` (numpy, O(n^2) per
    Hessian) with LAPACK's dense Cholesky (O(n^3))."""

    name = "dense"

    def __init__(self):
        self._frames_of = _FrameCache()

    def derivatives(self, q, k, m, B, gravity=None):
        U, g, H = model.energy_derivatives(q, k, m, B, symmetric=False, frames=self._frames_of(q), gravity=gravity)
        return U, g, DenseHessian(H)

    def gradient(self, q, k, m, B, gravity=None):
        """(U, gradient), without the Hessian."""
        return model.energy_gradient(q, k, m, B, frames=self._frames_of(q), gravity=gravity)

    def energy(self, q, k, m, B, gravity=None) -> float:
        return model.energy(q, k, m, B, frames=self._frames_of(q), gravity=gravity)

    def points(self, q, lengths) -> np.ndarray:
        return model.points_from_rotations(self._frames_of(q)[1], lengths)
